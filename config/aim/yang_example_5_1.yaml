# Yang 1999, Example 5.1 / 5.2 (thesis-cases.md C5.2, C5.3): the 8-module, 5-DOF tree of
# Fig. 5.3 (two branches, v0-v1-v2-v4-v6 and v0-v1-v3-v5-v7). Layout as in
# yang_example_4_4.yaml. Joints e2, e3 are fixed (J_f2); the thesis's joints 1, 4, 5, 6, 7
# become joint_1 ... joint_5 of the converted assembly.
name: yang_example_5_1
description: Yang 1999 Example 5.1 / 5.2, 5-DOF tree (L_p1 base, L_c1, 2 x L_r2, 2 x L_p2, 2 x L_c2)
aim:
  - [[z, -y], 0,       0,       0,      0,      0,      0,      L_p1]
  - [[-z, x], [-y, x], [y, x],  0,      0,      0,      0,      L_c1]
  - [0,       [y, x],  0,       [z, x], 0,      0,      0,      L_r2]
  - [0,       0,       [x, y],  0,      [z, y], 0,      0,      L_r2]
  - [0,       0,       0,       [x, z], 0,      [z, x], 0,      L_p2]
  - [0,       0,       0,       0,      [y, z], 0,      [z, x], L_p2]
  - [0,       0,       0,       0,      0,      [y, x], 0,      L_c2]
  - [0,       0,       0,       0,      0,      0,      [y, x], L_c2]
  - [J_p1,    J_f2,    J_f2,    J_r3,   J_r3,   J_p3,   J_p3]
