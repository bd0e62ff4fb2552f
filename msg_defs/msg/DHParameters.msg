# One row of the extended D-H table (Giusti & Althoff 2015, Sec. III-A) with
# the rigid body it moves (Sec. III-B), see docs/conventions.md.
#
#   A_i^{i-1}(q) = Tz(-p) Rz(gamma + q) Tx(a) Rx(alpha) Tz(n)   revolute
#   A_i^{i-1}(q) = Tz(-p + q) Rz(gamma) Tx(a) Rx(alpha) Tz(n)   prismatic
#
# a, p, n       m;  alpha, gamma, phi  rad (phi: eq. (3), needed for the flange)
# joint_type    FIXED (the first row), REVOLUTE or PRISMATIC
# joint         0-based index of the joint that moves this link, -1 for FIXED
# parent_frame  index of the D-H frame this row starts from (row j ends at frame j+1);
#               j for every row of a chain, the parent module's frame on a tree (docs/trees.md)
# mass          kg
# com           centre of mass in this D-H frame, m
# inertia_com   kg m^2 about the centre of mass along the D-H axes, [ixx iyy izz ixy ixz iyz]

uint8 REVOLUTE=0
uint8 PRISMATIC=1
uint8 FIXED=2

float64 a
float64 alpha
float64 p
float64 n
float64 gamma
float64 phi
uint8 joint_type
int32 joint
int32 parent_frame
float64 mass
float64[3] com
float64[6] inertia_com
