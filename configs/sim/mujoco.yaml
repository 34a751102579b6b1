# The MuJoCo world (torch_aif.sim.MujocoWorld, docs/mujoco.md): MuJoCo integrates the arm built
# from the same URDF, and v is the detected marker in a rendered camera image (pip install
# "torch_aif[mujoco]"; headless rendering through EGL).
#   python train/paper.py sim=mujoco predictor=gp
defaults:
  - default
  - _self_
engine: mujoco
integrator: semi_implicit_euler   # MuJoCo's Euler with explicit damping (= the built-in rule); rk4 = MuJoCo's RK4
camera_period: 10                 # 100 Hz camera at dt = 1 ms (a rendered frame costs ~1-4 ms per arm on CPU)
joint_limits: clamp               # clamp | none (the built-in rules) | mujoco (MuJoCo's soft limits)
mujoco:
  render_scale: 0.5               # the 640x480 camera rendered at 320x240; detections are scaled back
  marker_radius: 0.02             # m
  link_radius: 0.01               # m, capsule skeleton (< marker_radius)
  min_marker_area: 3.0            # render pixels the detector needs
