# torch_aif.learners.InertialPredictor options for h: (a, q, qd) (3n) -> qdd (n).
# The URDF's kinematic tree is known; the 10 inertial parameters per body and the joint damping
# are learned online by recursive least squares on the torques (torch_aif/learners/inertial.py).
# h only: pair it with a g_v learner, e.g. `predictor=gp h=inertial`.
kind: inertial
options:
  ridge: 1.0e-6          # relative ridge toward the prior (a 1 kg point mass per body)
  forgetting: 1.0        # per-sample forgetting factor (1 = none; adapt forgets on a detected change)
  forget_factor: 0.0     # weight left to the old data when the change detector fires (the old estimate becomes the prior)
  prior_rows: 0.0        # > 0: hold the old estimate with that many old samples' information (100: 3-DOF adapt's peak h error 66
                         # vs 2.5e5, still failing; but a 1.5 kg payload with 320 rich samples stays near the old body: off)
