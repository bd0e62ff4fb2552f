# The cube modules of Yang Guilin's thesis (1999), chapter 2: Tables 2.1-2.5 and the derived
# geometry of thesis-spec.md §1.2 (../shared/papers/). This is NOT a module library: it is the
# raw data that modrobot_ros.aim (and the console script modrobot_aim2assembly) reads to turn an
# Assembly Incidence Matrix into ordinary module records (see docs/yang_cubes.md).
#
# Units are SI (m, kg, kg·m², rad, m/s, N·m, N), as in the thesis's dynamics chapter; the
# thesis's kinematics chapters use mm, the converter does not.
#
# Frames (thesis-spec §0, §1.2):
# * module frame: at the cube centre, axes normal to the faces; for a joint module +z points out
#   through the moving (actuated) socket. Every CM and inertia below is in this frame.
# * connector frame: origin on the connector face that mates with the PARENT module, +z toward
#   the child along the connection normal, +x toward the locating hole.
#   Connector CMs and inertias are in this frame.
# * inertia_com: the diagonal [Ixx, Iyy, Izz] about the CM, axes parallel to the module frame
#   (connector frame for connectors), as printed.
#
# The modules were never built; these are fixture data (thesis-spec §12, item 8). Data pitfalls
# kept on purpose because the thesis's examples use them (thesis-spec §1.1): the small and the
# large connector share one inertia, and the small connector with its tube has a smaller axial
# inertia (0.0065) than the bare one (0.0081). The bare connectors' tensors also violate the
# triangle inequality (0.0004 + 0.0004 < 0.0081); they only ever enter a record summed with a
# cube, whose sum is a valid rigid body.

# d_e: length of every connector and of the adapter (thesis-spec §1.2, [verified] by
# Example 4.1's 350 mm = 137.5 + 75 + 137.5).
connector_length: 0.075

modules:
  # Table 2.1, revolute joint modules. Limits: the thesis gives none for position (§10);
  # velocity is the maximum output speed (40 | 35 rpm), effort the maximum output torque.
  L_r1:
    kind: revolute
    size: large
    edge: 0.275            # cube edge; every socket face is edge/2 = 137.5 mm from the centre
    mass: 20.5
    com: [0.0, 0.0, 0.044]
    inertia_com: [0.173, 0.173, 0.165]
    limits: {position: [-3.141592653589793, 3.141592653589793], velocity: 3.6651914291880923,
             effort: 570.0}
  L_r2:
    kind: revolute
    size: small
    edge: 0.2
    mass: 7.0
    com: [0.0, 0.0, 0.027]
    inertia_com: [0.0313, 0.0313, 0.0306]
    limits: {position: [-3.141592653589793, 3.141592653589793], velocity: 4.1887902047863905,
             effort: 157.0}
  # Table 2.2, prismatic joint modules: a cube plus a cylinder (0.275 long, Ø0.25 | 0.2 long,
  # Ø0.175) along +z. Mass and inertia exclude the moving tube, which is counted with the
  # connector bolted to the moving socket (Table 2.5). The moving (+z) face is at half cube +
  # cylinder length at zero stroke (thesis-spec §1.2, [verified] by Table 6.6 and Example 5.1);
  # positive q extends the tube. Position limits: [0, working stroke]; velocity: maximum output
  # speed; effort: maximum output force.
  L_p1:
    kind: prismatic
    size: large
    edge: 0.275
    moving_face: 0.4125
    mass: 24.0
    com: [0.0, 0.0, 0.070]
    inertia_com: [0.267, 0.267, 0.222]
    limits: {position: [0.0, 0.15], velocity: 0.292, effort: 7085.0}
  L_p2:
    kind: prismatic
    size: small
    edge: 0.2
    moving_face: 0.3
    mass: 8.5
    com: [0.0, 0.0, 0.050]
    inertia_com: [0.0592, 0.0592, 0.0434]
    limits: {position: [0.0, 0.1], velocity: 0.267, effort: 2463.0}
  # Table 2.3, cubic link modules (passive, no joint).
  L_c1:
    kind: cubic
    size: large
    edge: 0.275
    mass: 5.2
    com: [0.0, 0.0, 0.0]
    inertia_com: [0.115, 0.115, 0.115]
  L_c2:
    kind: cubic
    size: small
    edge: 0.2
    mass: 2.1
    com: [0.0, 0.0, 0.0]
    inertia_com: [0.025, 0.025, 0.025]

# Table 2.4 (plain) and Table 2.5 (bolted to the moving socket of a prismatic module, the
# moving tube included). The connector between two modules follows from their sizes: large
# connector (large-large, joint index 1: J_r1, J_p1, J_f1), adapter (large-small, index 2),
# small connector (small-small, index 3) (thesis-spec §1.3).
connectors:
  large:
    index: 1
    plain: {mass: 0.85, com: [0.0, 0.0, 0.0], inertia_com: [0.0004, 0.0004, 0.0081]}
    with_tube: {mass: 4.0, com: [0.0, 0.0, -0.087], inertia_com: [0.0377, 0.0377, 0.0582]}
  adapter:
    index: 2
    plain: {mass: 0.6, com: [0.0, 0.0, -0.007], inertia_com: [0.0003, 0.0003, 0.0045]}
    with_tube: {mass: 3.75, com: [0.0, 0.0, -0.108], inertia_com: [0.0317, 0.0317, 0.0546]}
  small:
    index: 3
    plain: {mass: 0.45, com: [0.0, 0.0, 0.0], inertia_com: [0.0004, 0.0004, 0.0081]}
    with_tube: {mass: 1.95, com: [0.0, 0.0, -0.065], inertia_com: [0.0110, 0.0110, 0.0065]}
