# torch_aif.learners.MLPPredictor options for h: (a, q, qd) (3n) -> qdd (n)
kind: mlp
options:
  hidden: [64, 64]
  activation: tanh
  lr: 0.003
  lr_decay_steps: 5000     # lr / sqrt(1 + steps / 5000), floor lr_min (1e-4)
  steps_per_update: 10     # Adam steps per update call (one call every learn.update_period);
                           # null = the learner's replay-ratio rule (replay_ratio rows per sample)
  batch_size: 128
  new_fraction: 0.25
  buffer_capacity: 20000   # the bounded replay memory (fifo)
  buffer_policy: fifo
  warmup: 2000
  max_grad_norm: 10.0      # global gradient-norm clip per Adam step (normalised units; 0 = off). 1.0 clipped the
                           # online updates while reaching: paper mlp 11/21 joint goals (median 0.010 rad); 10 never
                           # clipped there (21/21, the same numbers as no clip) and still bounds a wild batch
