# Two arms on one torso (docs/trees.md): the torso module t of
# branching_kit.yaml on a floor mount, and on each of its two output connectors
# an [a-b-c] arm of Giusti & Althoff 2015's Table III modules. 7 joints:
# joint_1 the torso, joints 2-4 the arm on connector 0 (+y), joints 5-7 the arm
# on connector 1 (-y); the leaves are modules 3 and 6 (flanges flange_4, flange_7).
library: [../modules/paper_table3.yaml, ../modules/branching_kit.yaml]   # relative to this file
modules:                                  # bus order: parents before children
  - {name: torso, type: t}                # on the base
  - {name: left_1, type: a, parent: torso, connector: 0}
  - {name: left_2, type: b}               # no parent given: the entry before, connector 0
  - {name: left_3, type: c}
  - {name: right_1, type: a, parent: torso, connector: 1}
  - {name: right_2, type: b}
  - {name: right_3, type: c}
base: {xyz: [0, 0, 0], rpy: [0, 0, 0]}    # world2base: the torso's input frame
gravity: [0, 0, -9.81]                    # world frame, m/s^2
