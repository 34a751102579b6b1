# Paper Fig. 6: active inference to a joint goal (default: the robot's home goal, q* = [0.1, -0.1]
# on the default arm) or an image goal.
#   python train/reach.py goal.n_random=20
#   python train/reach.py goal.kind=image goal.n_random=10
defaults:
  - reach_schema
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
duration: 5.0
learn_online: true      # h keeps learning from the agent's own stream (corrects its bias at rest)
online:
  sample_period: 0.01
  update_period: 0.05
  new_fraction: 0.75    # while acting: 3/4 of each mini-batch from the newest samples
  steps_per_update: 20
  lr: 5.0e-4            # mlp: Adam's rate while acting (its own decayed rate, ~7e-3 after learn, chased the
                        # newest noisy samples; results/noisy_online_lr/, results/noisy_online_g_v/);
                        # null = keep the learner's rate
  learn_g_v: true       # g_v learns online too (from the sensed q, v): its bias at a held posture no
                        # longer pulls the belief off the true angle (noisy default arm, mlp, goal
                        # seeds 0-5: 44/66 goals at lr 1e-3 with g_v fixed -> 63/66; results/noisy_online_g_v/)
goal:
  kind: joint
  q: null              # null = the home goal: [0.1, -0.1] on the default arm (the paper's Fig. 6 goal)
  n_random: 0           # > 0: that many random reachable goals as well (batched)
  margin_fraction: 0.1  # random goals inside the joint ranges shrunk by 10 % at each end
