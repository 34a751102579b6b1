# The oscillator's own defaults (no joint feedback, not sized to the body).
seed_offset: 0
scaled: false
options: {}
