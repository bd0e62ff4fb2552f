# IK targets for config/assemblies/two_arm_torso.yaml (modrobot_inspect --ik):
#   modrobot_inspect config/assemblies/two_arm_torso.yaml --ik config/ik/two_arm_torso.yaml
# Frames: flange_4 is the end of the arm on the torso's connector 0 (+y), flange_7 of the
# arm on connector 1 (-y). World frame, m.
options: {tolerance: 1.0e-6}
targets:
  - name: both_hands            # a hybrid target on two leaves, solved as one system
    targets:
      - {frame: flange_4, position: [-0.0042, 0.7383, 0.2]}
      - {frame: flange_7, position: [0.0092, -0.6886, 0.2]}
  - name: left_hand_only
    frame: flange_4
    position: [-0.5263, 0.5935, 0.2]   # the arms move in the horizontal plane z = 0.2 m
