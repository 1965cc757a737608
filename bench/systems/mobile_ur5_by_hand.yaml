# Mobile UR5 written by hand (the benchmarks' fallback when config/mobile_ur5.yaml, which
# imports the UR5 from its URDF, cannot be loaded by this checkout).
#
# The large arm is the vehicle of config/mobile_manipulator.yaml (prismatic X, Y and the
# yawing chassis of mass m3), with the mount L3 ahead of the yaw axis.  The small arm is
# the 6-DOF UR5 of example-robot-data (robots/ur_description/urdf/ur5_robot.urdf),
# transcribed by hand: each joint's origin and axis and each link's inertial (mass, COM,
# inertia about the COM in link axes) are the URDF's; its 1.57079632679 is written pi/2.
# The UR5's base_link (4 kg, fixed to the mount) is left out: it rides on the chassis.
# Checked against Pinocchio's model of the URDF (M agrees to 1e-11).
#
# Coordinates, in order:
#   base_x, base_y, base_yaw, shoulder_pan_joint, shoulder_lift_joint, elbow_joint,
#   wrist_1_joint, wrist_2_joint, wrist_3_joint
name: mobile_ur5
gravity: [0, 0, -g0]
parameters:
  g0: 9.81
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
        inertia: {ixx: I3x, iyy: I3y, izz: I3z}
  tip: {xyz: [L3, 0, 0], rpy: [0, 0, 0]}
small_arm:
  name: ur5
  joints:
    - name: shoulder_pan_joint
      type: revolute
      axis: [0, 0, 1]
      origin: {xyz: [0, 0, 0.089159], rpy: [0, 0, 0]}
      link:
        name: shoulder_link
        mass: 3.7
        com: [0, 0, 0]
        inertia: {ixx: 0.010267495893, iyy: 0.010267495893, izz: 0.00666}
    - name: shoulder_lift_joint
      type: revolute
      axis: [0, 1, 0]
      origin: {xyz: [0, 0.13585, 0], rpy: [0, pi/2, 0]}
      link:
        name: upper_arm_link
        mass: 8.393
        com: [0, 0, 0.28]
        inertia: {ixx: 0.22689067591, iyy: 0.22689067591, izz: 0.0151074}
    - name: elbow_joint
      type: revolute
      axis: [0, 1, 0]
      origin: {xyz: [0, -0.1197, 0.425], rpy: [0, 0, 0]}
      link:
        name: forearm_link
        mass: 2.275
        com: [0, 0, 0.25]
        inertia: {ixx: 0.049443313556, iyy: 0.049443313556, izz: 0.004095}
    - name: wrist_1_joint
      type: revolute
      axis: [0, 1, 0]
      origin: {xyz: [0, 0, 0.39225], rpy: [0, pi/2, 0]}
      link:
        name: wrist_1_link
        mass: 1.219
        com: [0, 0, 0]
        inertia: {ixx: 0.111172755531, iyy: 0.111172755531, izz: 0.21942}
    - name: wrist_2_joint
      type: revolute
      axis: [0, 0, 1]
      origin: {xyz: [0, 0.093, 0], rpy: [0, 0, 0]}
      link:
        name: wrist_2_link
        mass: 1.219
        com: [0, 0, 0]
        inertia: {ixx: 0.111172755531, iyy: 0.111172755531, izz: 0.21942}
    - name: wrist_3_joint
      type: revolute
      axis: [0, 1, 0]
      origin: {xyz: [0, 0, 0.09465], rpy: [0, 0, 0]}
      link:
        name: wrist_3_link
        mass: 0.1879
        com: [0, 0, 0]
        inertia: {ixx: 0.0171364731454, iyy: 0.0171364731454, izz: 0.033822}
  tip: {xyz: [0, 0.0823, 0], rpy: [0, 0, pi/2]}
