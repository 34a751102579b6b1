# MatsuokaOscillator options sized from the body (torch_aif.sim.scaled_exploration: joint ranges,
# effort limits, mass matrix and gravity torques over the ranges), the same rule for every arm.
# Keys given under options override the scaled ones (per-joint lists need one value per joint).
# The hand-tuned options of the default arm (issues 2-9) are oscillator=default_arm.
seed_offset: 0
scaled: true
options: {}
