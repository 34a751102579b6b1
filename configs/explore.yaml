# train/explore.py: the paper's Fig. 3, an arm (default: the default arm) driven by the Matsuoka oscillator.
# Schema: torch_aif/experiments/schemas_explore.py (ExploreConfig). Override with key=value.
name: ""              # run directory runs/explore/<name>; "" = UTC timestamp
out_dir: runs
seed: 0
dtype: float64
device: cpu
threads: 1            # one arm = tiny tensors: intra-op threads only add latency
duration: 60.0        # s simulated
log_period: 0.01      # s between tensorboard scalar points
coverage_bins: 10     # joint grid (per joint) for the coverage metric
limit_margin: 0.05    # rad: "near a joint limit"
tensorboard: true
figures: true
progress: false
robot:
  urdf: null          # null = torch_aif.robot.DEFAULT_URDF
  ee_link: null
  gravity: [0.0, 0.0, -9.81]
sim:
  dt: 0.001
  integrator: semi_implicit_euler   # one forward-dynamics call per step (rk4: four)
  noise: {q: 0.0, qd: 0.0, v: 0.0, vd: 0.0}
  joint_limits: clamp
  seed: null
oscillator:
  seed_offset: 0
  scaled: true        # torch_aif.sim.scaled_exploration(arm): sized from the body, any arm
  options: {}         # overrides of the scaled options (oscillator.scaled=false + the options of
                      # configs/oscillator/default_arm.yaml give the old hand-tuned default-arm run)
