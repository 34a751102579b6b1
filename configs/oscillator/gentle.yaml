# A slow, small oscillation (the inference tests' Fig. 4 setting): gain 1.5 N m, the shoulder's
# gravity torque as bias so the arm stays inside its limits; open loop.
seed_offset: 0
scaled: false   # hand-set for the default arm
options:
  gain: 1.5
  bias: [-4.0, 0.0]
