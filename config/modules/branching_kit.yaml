# A torso module with two output connectors, for two-branch assemblies
# (docs/trees.md). Same conventions and sizes as paper_table3.yaml: SI units,
# inertia [ixx, iyy, izz, ixy, ixz, iyz] about the origin of the part's
# connector frame, expressed in that frame.
#
# t: a revolute joint about the vertical input axis (like module b), then two
#    arms 0.1 m above the joint point: connector 0 points along +y of the joint
#    frame, connector 1 along -y, each 0.1 m out (alpha = -pi/2 and +pi/2, n = 0.1).
#    Each output carries half of the distal body (0.5 kg, a cylinder about its end).
modules:
  t:
    joint_type: revolute
    proximal: {a: 0.0, alpha: 0.0, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5, com: [0, 0, 0.05], inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
    distal:
      - {a: 0.0, alpha: -1.5707963267948966, p: -0.1, n: 0.1, delta: 0.0, mass: 0.5, com: [0, 0, -0.05], inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
      - {a: 0.0, alpha: 1.5707963267948966, p: -0.1, n: 0.1, delta: 0.0, mass: 0.5, com: [0, 0, -0.05], inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
    joint:    {delta: 0.0, friction: 3.0, limits: {position: [-3.1416, 3.1416], velocity: 3.0, effort: 20.0}}
