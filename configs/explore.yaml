# train/explore.py: the paper's Fig. 3, an arm (default: the default arm) driven by the Matsuoka oscillator.
# Schema: torch_aif/experiments/schemas_explore.py (ExploreConfig). Same command line as every script:
#   python train/explore.py robot=panda duration=30 sim=noisy
defaults:
  - explore_schema
  - robot: default
  - sim: default
  - _self_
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
oscillator:
  seed_offset: 0
  scaled: true        # torch_aif.sim.scaled_exploration(arm): sized from the body, any arm
  options: {}         # overrides of the scaled options (oscillator.scaled=false + the options of
                      # configs/oscillator/default_arm.yaml give the old hand-tuned default-arm run)
