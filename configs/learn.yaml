# Explore with the Matsuoka oscillator, stream samples into a bounded replay buffer and learn
# g_v and h continually; held-out nMSE every learn.eval_period seconds.
#   python train/learn.py predictor=gp learn.duration=30
defaults:
  - learn_schema
  - robot: default
  - sim: default
  - predictor: mlp
  - oscillator@learn.oscillator: default
  - _self_
name: default
threads: 1          # small tensors: intra-op threads only add latency (0 = torch default)
learn:
  duration: 10.0        # s simulated, per arm
  batch: 32             # arms explored in parallel (320 arm-seconds of experience)
  sample_period: 0.01   # one (x, y) pair per arm every 10 ms
  update_period: 0.05   # learner update every 50 ms with the samples since the last one
  qdd_target: auto      # smoothed when sim.noise.qd > 0 (learners.smoothing), else central difference
  eval_period: 2.0
  heldout_duration: 5.0
  heldout_seed_offset: 1000
checkpoint_period: 2.0
