# Paper Fig. 4: perception without action (the oscillator moves the arm, the agent only infers).
#   python train/perceive.py predictor=analytic
#   python train/perceive.py predictor=mlp pretrained=runs/learn/default
defaults:
  - perceive_schema
  - robot: default
  - sim: default
  - predictor: mlp
  - agent: default
  - oscillator@learn.oscillator: default
  - oscillator@oscillator: default
  - _self_
name: default
threads: 1          # small tensors: intra-op threads only add latency (0 = torch default)
agent_backend: eager  # eager | inductor | dynamo: the agent step compiled by FastAgent (same numbers; lwpr: dynamo) | auto: inductor for mlp/gp models
oscillator:
  seed_offset: 500    # other oscillator seeds than the learning stream
log_period: 0.002
agent:
  n_iter: 4           # belief sub-steps per sample: with 1 the belief jumps at ~7 rad/s (measured)
learn:                  # used when the models are learned in this run (no pretrained=...)
  duration: 5.0
  batch: 32
  eval_period: 1.0
  heldout_duration: 3.0
