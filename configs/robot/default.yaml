# The 2-DOF arm that ships with the package (torch_aif.robot.DEFAULT_URDF) and its camera.
urdf: null          # a URDF file, or a zoo robot name (panda, ur5, ...: torch_aif.robot.zoo); null = DEFAULT_URDF
ee_link: null       # null = the zoo entry's, else the last link of the chain
locked_joints: {}   # joint name -> position at which it is made fixed (rad or m)
gravity: [0.0, 0.0, -9.81]
payload:
  mass: 0.0
  com_offset: null
camera:
  mode: null        # null = inferred: frame set -> frame, xyz set -> pose, else default
                    # default: the URDF link camera_optical_frame if the arm has it, else auto
  frame: null       # frame: this URDF link is the camera (OpenCV axes: z forward, x right, y down)
  # pose: on link `parent` (null = root) at `xyz`, turned by `rpy` or looking at `look_at` (with `up`)
  #   camera: {xyz: [1.5, -1.5, 1.2], look_at: [0.3, 0.0, 0.6]}
  # auto: a fixed camera framing the whole end-effector workspace in `fill` of the image
  #   camera: {mode: auto, fill: 0.8}
  width: 640
  height: 480
  fx: null          # null = 500 (frame, pose) or width (auto); fy null = fx; cx, cy null = image centre
