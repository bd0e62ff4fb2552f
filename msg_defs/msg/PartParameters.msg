# Kinematic and dynamic parameters of one part (proximal or distal) of a module.
#
# Kinematics: the extended D-H parameters of Table I of Giusti & Althoff (2015),
# "Automatic centralized controller design for modular and reconfigurable robot
# manipulators". The proximal part runs from the module's input connector frame
# to the joint point PJ, the distal part from PJ to the output connector frame.
# Dynamics: Table II of the same paper. All values are SI.
#
# a      a^pl / a^dl: length of the common normal, m.
# alpha  alpha^pl / alpha^dl: twist about the common normal, rad.
# p      p^pl / p^dl: z coordinate of the start point from the first auxiliary frame o', m.
# n      n^pl / n^dl: z coordinate of the end point from the second auxiliary frame o'', m.
# delta  delta^pl / delta^dl: angle between x' and the connector x axis (x_in for proximal,
#        x_out for distal), counter-clockwise positive, rad.
# mass   mass of the part, kg (>= 0).
# com    centre of mass of the part, in the part's connector frame
#        (input frame for proximal, output frame for distal), m, [x, y, z].
# inertia  inertia tensor of the part, kg m^2, in the order [ixx, iyy, izz, ixy, ixz, iyz],
#          about the connector-frame origin (not the centre of mass), expressed in that frame.

float64 a
float64 alpha
float64 p
float64 n
float64 delta
float64 mass
float64[3] com
float64[6] inertia
