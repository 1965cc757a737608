# Macro/micro manipulator: the paper's case study 5.2.
#
# The large arm is RALF, a two-link arm with long flexible links: two revolute-Z
# joints, each moving an Euler-Bernoulli beam with one clamped-free mode bending along
# y (in the plane of motion).  Joint 2 sits in the deflected tip frame of link 1, so
# its origin is the identity, and so is RALF's mount frame at the tip of link 2.  The
# small arm is SAM, a rigid two-link arm (links 3 and 4) on RALF's tip.
#
# Coordinates, in the paper's order:
#   ralf_joint1, ralf_joint2, ralf_link1_mode1, ralf_link2_mode1, sam_joint1, sam_joint2
# The paper's d3 and d4 are the SAM link inertias about the joint axes, so the
# inertia about the COM is d - m*c**2.  The SAM links are modelled as slender rods
# along x (ixx = 0, iyy = izz) so that the inertia is physical; only izz enters the
# planar dynamics.  The plane is vertical: gravity is along -y.
#
# The paper printed this case without the tip slope rotation; set tip_rotation to
# false on both links to reproduce that form.
#
# Numbers are plausible SI values for a RALF-like 2 x 3 m aluminium arm (kg, m, N m^2).
# damping_ratio 0.005 (0.5 % of critical, of each link's own clamped mode) is a typical
# structural damping of a light metal beam; it enters as D q' (see core/damping.py).
name: macro_micro
gravity: [0, -g0, 0]
parameters:
  g0: 9.81
  # RALF links: length, mass per length (rho*A), flexural rigidity (E*I)
  l1: 3.0
  rhoA1: 4.0
  EI1: 20000.0
  l2: 3.0
  rhoA2: 4.0
  EI2: 20000.0
  # SAM links: length, COM distance, mass, inertia about the joint axis
  l3: 0.4
  l3c: 0.2
  m3: 5.0
  d3: 0.3
  l4: 0.3
  l4c: 0.15
  m4: 3.0
  d4: 0.1
large_arm:
  name: ralf
  joints:
    - name: ralf_joint1
      type: revolute
      axis: [0, 0, 1]
      link:
        name: ralf_link1
        flexible:
          length: l1
          mass_per_length: rhoA1
          flexural_rigidity: EI1
          bending: y
          modes: 1
          shape: clamped_free
          tip_rotation: true
          damping_ratio: 0.005
    - name: ralf_joint2
      type: revolute
      axis: [0, 0, 1]
      origin: {xyz: [0, 0, 0], rpy: [0, 0, 0]}
      link:
        name: ralf_link2
        flexible:
          length: l2
          mass_per_length: rhoA2
          flexural_rigidity: EI2
          bending: y
          modes: 1
          shape: clamped_free
          tip_rotation: true
          damping_ratio: 0.005
  tip: {xyz: [0, 0, 0], rpy: [0, 0, 0]}
small_arm:
  name: sam
  joints:
    - name: sam_joint1
      type: revolute
      axis: [0, 0, 1]
      link:
        name: sam_link3
        mass: m3
        com: [l3c, 0, 0]
        inertia: {ixx: 0, iyy: d3 - m3*l3c**2, izz: d3 - m3*l3c**2}
    - name: sam_joint2
      type: revolute
      axis: [0, 0, 1]
      origin: {xyz: [l3, 0, 0], rpy: [0, 0, 0]}
      link:
        name: sam_link4
        mass: m4
        com: [l4c, 0, 0]
        inertia: {ixx: 0, iyy: d4 - m4*l4c**2, izz: d4 - m4*l4c**2}
  tip: {xyz: [l4, 0, 0], rpy: [0, 0, 0]}
