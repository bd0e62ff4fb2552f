# The [b-a-b-a-c] arm of Giusti & Althoff 2015, Section IV, on a floor mount.
library: ../modules/paper_table3.yaml   # relative to this file
chain: [b, a, b, a, c]                  # base first; an entry may also be {type: b, uid: 0x...}
base: {xyz: [0, 0, 0], rpy: [0, 0, 0]}  # world2base: the first module's input frame
gravity: [0, 0, -9.81]                  # world frame, m/s^2
