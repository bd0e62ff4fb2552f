# Yang 1999, Example 4.4 (thesis-cases.md C4.4): the 7-module 6R serial robot of Table 4.1.
# Rows v0..v6 in BFS order (v0 = base), one column per connector e1..e6, each cell the port
# vector [p, q] of the socket the connector uses ("+" omitted as in the thesis), the module
# type last; the last row is the joint types. Convert with
#   modrobot_aim2assembly config/aim/yang_example_4_4.yaml \
#       -o config/assemblies/yang_example_4_4.yaml
name: yang_example_4_4
description: Yang 1999 Example 4.4 / Table 4.1, 6R serial robot (L_r1 x5, L_r2, L_c2)
aim:
  - [[z, y],  0,       0,       0,       0,       0,       L_r1]
  - [[-x, y], [z, y],  0,       0,       0,       0,       L_r1]
  - [0,       [x, y],  [z, -x], 0,       0,       0,       L_r1]
  - [0,       0,       [y, x],  [z, y],  0,       0,       L_r1]
  - [0,       0,       0,       [x, -z], [z, y],  0,       L_r1]
  - [0,       0,       0,       0,       [-x, y], [z, y],  L_r2]
  - [0,       0,       0,       0,       0,       [x, y],  L_c2]
  - [J_r1,    J_r1,    J_r1,    J_r1,    J_r2,    J_r3]
