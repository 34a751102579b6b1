# The hand-tuned MatsuokaOscillator options of the default 2-DOF arm (= torch_aif.sim.
# DEFAULT_ARM_EXPLORATION), as used before the scaled default: feed-forward bias, an encoder-only
# spring kp/kd that keeps the joints off their stops, slow amplitude and offset modulation.
seed_offset: 0
scaled: false
options:
  gain: [12.0, 4.5]
  bias: [-4.5, 0.0]
  kp: [6.0, 2.0]
  kd: [0.5, 0.2]
  mod_depth: 0.5
  mod_period: [13.0, 17.0]
  bias_mod: [1.5, 0.5]
  bias_mod_period: [23.0, 29.0]
