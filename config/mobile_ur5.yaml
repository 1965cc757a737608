# Mobile UR5: the planar vehicle of the paper's case study 5.1 carrying a UR5 arm.
#
# The large arm is the vehicle of config/mobile_manipulator.yaml: two prismatic joints
# (base_x, base_y) move massless carriages along the world X and Y axes and a revolute
# joint (base_yaw) turns the chassis (mass m3) about Z.  The small arm is the UR5 of
# urdf/ur5.urdf (a copy from example-robot-data, see urdf/LICENSE), mounted L3 ahead of
# the yaw axis: the serial chain from base_link to tool0, six revolute joints.  The
# fixed joint wrist_3_link -> tool0 is merged into wrist_3_link (tool0 is massless), so
# the small arm's tip frame is the tool0 frame.  base_link (4 kg) does not move with the
# UR5's joints but rides on the chassis: it comes in as the small arm's first joint, the
# fixed joint base_link_fixed (no coordinate), so its mass is part of M.
#
# Coordinates (9):
#   base_x, base_y, base_yaw, shoulder_pan_joint, shoulder_lift_joint, elbow_joint,
#   wrist_1_joint, wrist_2_joint, wrist_3_joint
# The vehicle's numbers are plausible SI values (kg, m, kg m^2, m/s^2); the UR5's come
# from its URDF (numbers, not parameters).
name: mobile_ur5
gravity: [0, 0, -g0]
parameters:
  g0: 9.81
  # chassis: a 1.0 m x 0.6 m x 0.4 m box of 60 kg
  m3: 60.0
  I3x: 2.6
  I3y: 5.8
  I3z: 6.8
  L3: 0.4
large_arm:
  name: vehicle
  joints:
    - name: base_x
      type: prismatic
      axis: [1, 0, 0]
      link: {name: base_x_link}
    - name: base_y
      type: prismatic
      axis: [0, 1, 0]
      link: {name: base_y_link}
    - name: base_yaw
      type: revolute
      axis: [0, 0, 1]
      link:
        name: chassis
        mass: m3
        com: [0, 0, 0]
        inertia: {ixx: I3x, iyy: I3y, izz: I3z, ixy: 0, ixz: 0, iyz: 0}
  tip: {xyz: [L3, 0, 0], rpy: [0, 0, 0]}
small_arm:
  name: ur5
  urdf: urdf/ur5.urdf          # relative to this file; package:// URIs work too
  root_link: base_link
  tip_link: tool0
