# The modules a, b and c of Giusti & Althoff 2015, Table III (SI units).
#
# Kinematics (Table I) and dynamics (Table II) are the paper's values; the
# inertia order is [ixx, iyy, izz, ixy, ixz, iyz], about the origin of the
# part's connector frame (proximal: input frame, distal: output frame) and
# expressed in that frame (the paper's values are solid cylinders about their
# ends). alpha = -pi/2 and delta_j = pi are written to 17 digits.
#
# Joint limits are NOT in the paper (Table III gives none). They are our
# plausible choices for small modules of this size and mass:
#   revolute a, b: +-pi rad, 3 rad/s, 20 N m (gravity needs < 7 N m on [b-a-b-a-c]);
#   prismatic c:  -0.1 .. 0.2 m, 1 m/s, 50 N (the Section IV motion goes to 0.1 m).
modules:
  a:
    joint_type: revolute
    proximal: {a: 0.0, alpha: -1.5707963267948966, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5, com: [0, 0, 0.05], inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
    distal:   {a: 0.0, alpha: -1.5707963267948966, p: 0.0, n: 0.1, delta: 0.0, mass: 0.5, com: [0, 0, -0.05], inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
    joint:    {delta: 3.141592653589793, friction: 3.0, limits: {position: [-3.1416, 3.1416], velocity: 3.0, effort: 20.0}}
  b:
    joint_type: revolute
    proximal: {a: 0.0, alpha: 0.0, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5, com: [0, 0, 0.05], inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
    distal:   {a: 0.0, alpha: 0.0, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5, com: [0, 0, -0.05], inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
    joint:    {delta: 0.0, friction: 3.0, limits: {position: [-3.1416, 3.1416], velocity: 3.0, effort: 20.0}}
  c:
    joint_type: prismatic
    proximal: {a: 0.0, alpha: 0.0, p: -0.1, n: 0.0, delta: 0.0, mass: 0.5, com: [0, 0, 0.05], inertia: [2.0e-3, 2.0e-3, 0.65e-3, 0, 0, 0]}
    distal:   {a: 0.0, alpha: 0.0, p: -0.05, n: 0.0, delta: 0.0, mass: 0.25, com: [0, 0, -0.025], inertia: [0.36e-3, 0.36e-3, 0.31e-3, 0, 0, 0]}
    joint:    {delta: 0.0, friction: 3.0, limits: {position: [-0.1, 0.2], velocity: 1.0, effort: 50.0}}
