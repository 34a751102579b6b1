# Franka Panda (7 DOF) from example-robot-data (pip install "torch_aif[robots]"), URDF unedited,
# with a camera placed automatically to frame its whole end-effector workspace.
#   python train/reach.py robot=panda
urdf: panda         # torch_aif.robot.zoo name (or a URDF path)
ee_link: panda_hand # the finger joints beyond it are locked at 0
locked_joints: {}   # empty = the zoo entry's
gravity: [0.0, 0.0, -9.81]
payload:
  mass: 0.0
  com_offset: null
camera:
  mode: auto
  fill: 0.8
  width: 640
  height: 480
