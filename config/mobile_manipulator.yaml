# Mobile manipulator: the paper's case study 5.1.
#
# The large arm is the vehicle: two prismatic joints (base_x, base_y) move massless
# carriages along the world X and Y axes and a revolute joint (base_yaw) turns the
# chassis (mass m3) about Z.  The small arm is mounted L3 ahead of the yaw axis: a
# massless revolute-Z shoulder (joint 4), a shoulder pitch (joint 5, whose frame is
# rolled by pi/2 so that its Z axis is horizontal) carrying the upper arm (m5), and
# an elbow (joint 6, L5 along the upper arm) carrying the forearm (m6).
#
# Coordinates, in the paper's order q1..q6:
#   base_x, base_y, base_yaw, shoulder_yaw, shoulder_pitch, elbow
# With these conventions the printed M_CP and M_LS entries of section 5.1 come out
# exactly (C5 = cos q5, S34 = sin(q3 + q4)).  Only I3z of the chassis enters the
# dynamics (it only ever turns about Z); I3x and I3y make its inertia physical.
#
# Numbers are plausible SI values (kg, m, kg m^2, m/s^2), not the paper's.
name: mobile_manipulator
gravity: [0, 0, -g0]
parameters:
  g0: 9.81
  # chassis: a 1.0 m x 0.6 m x 0.4 m box of 60 kg
  m3: 60.0
  I3x: 2.6
  I3y: 5.8
  I3z: 6.8
  L3: 0.4
  # upper arm
  m5: 4.0
  L5: 0.5
  L5c: 0.25
  I5x: 0.01
  I5y: 0.09
  I5z: 0.09
  # forearm
  m6: 2.5
  L6c: 0.2
  I6x: 0.005
  I6y: 0.04
  I6z: 0.04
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
  name: arm
  joints:
    - name: shoulder_yaw
      type: revolute
      axis: [0, 0, 1]
      link: {name: turret}
    - name: shoulder_pitch
      type: revolute
      axis: [0, 0, 1]
      origin: {xyz: [0, 0, 0], rpy: [pi/2, 0, 0]}
      link:
        name: upper_arm
        mass: m5
        com: [L5c, 0, 0]
        inertia: {ixx: I5x, iyy: I5y, izz: I5z}
    - name: elbow
      type: revolute
      axis: [0, 0, 1]
      origin: {xyz: [L5, 0, 0], rpy: [0, 0, 0]}
      link:
        name: forearm
        mass: m6
        com: [L6c, 0, 0]
        inertia: {ixx: I6x, iyy: I6y, izz: I6z}
