# IK targets for config/assemblies/paper_babac.yaml (modrobot_inspect --ik):
#   modrobot_inspect config/assemblies/paper_babac.yaml --ik config/ik/paper_babac.yaml
# World frame, m; rpy in rad (URDF roll, pitch, yaw).
options: {tolerance: 1.0e-6}
targets:
  - name: reach_forward
    frame: flange
    position: [0.0868, -0.127, 0.9737]
  - name: out_of_reach            # 2 m away: the arm is under 1 m long, so this fails clearly
    frame: flange
    position: [2.0, 0.0, 0.5]
