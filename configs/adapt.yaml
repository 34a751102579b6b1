# Continual learning while acting: a payload is attached at attach_at seconds; h keeps learning.
defaults:
  - adapt_schema
  - robot: default
  - sim: default
  - predictor: mlp
  - agent: default
  - oscillator@learn.oscillator: default
  - _self_
name: default
threads: 1          # small tensors: intra-op threads only add latency (0 = torch default)
agent_backend: eager  # eager | inductor | dynamo: the agent step compiled by FastAgent (same numbers; lwpr: dynamo) | auto: inductor for mlp/gp models
learn:                  # used when the models are learned in this run (no pretrained=...)
  duration: 5.0
  batch: 32
  eval_period: 1.0
  heldout_duration: 3.0
duration: 25.0
attach_at: 5.0
payload: {mass: 0.5, com_offset: null}
goal_period: 2.5
online:
  sample_period: 0.01
  update_period: 0.05
  recent_window: 2.0
  new_fraction: 0.75    # while acting: 3/4 of each mini-batch from the newest samples
  steps_per_update: 20
  learn_g_v: true       # g_v learns online too (as in reach): noisy sensors, mlp, seed 0: goals after the
                        # payload 6/8 -> 8/8, the same detection and recovery; noise-free mlp and gp, seed 0:
                        # the same (results/noisy_online_g_v/)
  change_factor: 10.0   # a jump of the prequential h error > 10x its baseline = the body changed:
                        # h forgets its stored samples (mlp: replay buffer); 0 = off
agent:
  # the joint goal's integral action settles in ~2.9 s, longer than goal_period (2.5 s): with
  # goal_ki=1, seed 0, mlp: 0/10 goals within 0.01 rad at the goal switches (0.018-0.03 rad),
  # with 0: 10/10; the payload's recovery time the same (2.15 s). So adapt runs without it.
  goal_ki: 0.0
