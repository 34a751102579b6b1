# torch_aif.learners.ProjectivePredictor options for g_v: q (n) -> v (2) pixels.
# The URDF's forward kinematics are known; the camera's 3 x 4 projection is learned online
# (direct linear transform, torch_aif/learners/projective.py). g_v only: pair it with an h
# learner, e.g. `predictor=mlp g_v=projective h=inertial`.
kind: projective
options:
  forgetting: 1.0        # per-sample forgetting factor (1 = none)
