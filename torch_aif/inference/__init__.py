"""Active inference: free energy by autograd, belief and action updates, goals as terms of F.

Imports nothing from :mod:`torch_aif.robot` or :mod:`torch_aif.sim`: the models ``g_v``, ``h``
are any differentiable modules and observations are duck-typed tensors.

* :mod:`.free_energy` -- ``Belief``, ``Precisions``, the Gaussian terms of paper Eq. 11 and
  ``free_energy(belief, action, obs, g_v, h, precisions, goals) -> (F, terms)``.
* :mod:`.goals` -- ``JointGoal``, ``ImageGoal`` (attractor prior on ``mu2`` or static prior on
  ``mu``), DESIGN.md section 5.
* :mod:`.updates` -- belief update (Eq. 16; explicit, or linearly implicit in the Gauss-Newton
  curvature ``belief_curvature``), sensory action path (Eq. 21), direct Gauss-Newton action path,
  saturation with anti-windup.
* :mod:`.agent` -- ``agent_step`` (pure step) and ``ActiveInferenceAgent`` / ``AgentConfig``.
* :mod:`.fast` -- ``FastAgent`` / ``compile_agent``: the same step compiled (traced to ATen and
  compiled by Inductor, or ``torch.compile``; imported lazily: it pulls in the compiler stack).
* :mod:`.epoch` -- the counter of config/goal assignments that ``FastAgent`` keys on.
* :mod:`.linalg` -- ``spd_solve``: small SPD solves without LAPACK (unrolled Cholesky).
"""
from .agent import ActiveInferenceAgent, AgentConfig, AgentState, DivergenceError, agent_step
from .free_energy import (MODALITIES, Belief, Precisions, SensorSample, as_sensor_sample,
                          free_energy, free_energy_residuals, free_energy_terms, h_and_action_jacobian,
                          h_input, model_jacobian, model_jvp, visual_prediction)
from .goals import ImageGoal, JointGoal, damped_pseudo_inverse_direction, make_goal
from .updates import (belief_curvature, belief_gradient, belief_update, direct_action_step,
                      implicit_descent, saturate, sensory_action_gradient)

__all__ = [
    "ActiveInferenceAgent", "AgentConfig", "AgentState", "DivergenceError", "agent_step",
    "MODALITIES", "Belief", "Precisions", "SensorSample", "as_sensor_sample", "free_energy",
    "free_energy_residuals", "free_energy_terms", "h_and_action_jacobian", "h_input", "model_jacobian", "model_jvp", "visual_prediction", "ImageGoal", "JointGoal",
    "damped_pseudo_inverse_direction", "make_goal", "belief_curvature", "belief_gradient", "belief_update", "implicit_descent",
    "direct_action_step", "saturate", "sensory_action_gradient", "FastAgent", "compile_agent",
]


def __getattr__(name):
    # the compiled agent imports torch._dynamo / inductor; only pay for it when it is asked for
    if name in ("FastAgent", "compile_agent"):
        from . import fast
        return getattr(fast, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
