# Parameters of a module's joint (Giusti & Althoff 2015, Tables I and II). All values are SI.
#
# joint_type    REVOLUTE or PRISMATIC (constants below).
# delta         delta^j: angle between x''_pl and x'_dl with the joint at its zero position,
#               counter-clockwise positive, rad (the joint offset).
# friction      viscous friction coefficient F_J: N m s/rad (revolute) or N s/m (prismatic).
# position_min  lower joint limit: rad (revolute) or m (prismatic).
# position_max  upper joint limit: rad (revolute) or m (prismatic).
# velocity_max  largest joint speed magnitude: rad/s (revolute) or m/s (prismatic).
# effort_max    largest actuator effort magnitude: N m (revolute) or N (prismatic).

uint8 REVOLUTE=0
uint8 PRISMATIC=1

uint8 joint_type
float64 delta
float64 friction
float64 position_min
float64 position_max
float64 velocity_max
float64 effort_max
