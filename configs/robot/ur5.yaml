# Universal Robots UR5 (6 DOF) from example-robot-data (pip install "torch_aif[robots]"), URDF
# unedited, with a camera placed automatically to frame its whole end-effector workspace.
#   python train/reach.py robot=ur5
urdf: ur5           # torch_aif.robot.zoo name (or a URDF path)
ee_link: tool0
locked_joints: {}
gravity: [0.0, 0.0, -9.81]
payload:
  mass: 0.0
  com_offset: null
camera:
  mode: auto
  fill: 0.8
  width: 640
  height: 480
