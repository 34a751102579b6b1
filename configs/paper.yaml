# The paper's Figs. 3-6 in one go on a small default (a few minutes on 2 CPU cores).
defaults:
  - paper_schema
  - robot: default
  - sim: default
  - predictor: mlp
  - agent: default
  - oscillator@learn.oscillator: default
  - oscillator@oscillator: default   # the perceive stage's oscillator
  - _self_
name: default
threads: 1          # small tensors: intra-op threads only add latency (0 = torch default)
agent_backend: auto  # auto: the agent step compiled by FastAgent (inductor) for mlp/gp models, else eager | eager | inductor | dynamo (same numbers; lwpr: dynamo)
learn:
  duration: 5.0         # 32 arms x 5 s = 160 arm-seconds, 16k samples per model
  batch: 32
  eval_period: 1.0
  heldout_duration: 3.0
perceive_duration: 2.0
perceive_n_iter: 4        # belief sub-steps per sample while perceiving the fast exploration (1 is unstable at ~7 rad/s)
oscillator:
  seed_offset: 500       # perceive: other oscillator seeds than the learning stream
reach_duration: 5.0
reach_goal: null          # Fig. 6 goal of arm 0; null = the home goal ([0.1, -0.1] on the default arm, the paper's)
n_random_goals: 20
image_goals: 10
checkpoint_period: 1.0
reach_learn_online: true  # h keeps learning from the agent's own stream while it reaches
online:
  sample_period: 0.01
  update_period: 0.05
  new_fraction: 0.75      # while acting: 3/4 of each mini-batch from the newest samples
  steps_per_update: 20
