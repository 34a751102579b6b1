"""The world: batched simulator (built-in or MuJoCo), integrators, sensor noise, Matsuoka exploration."""
from .coverage import joint_coverage
from .exploration import exploration_ranges, scaled_exploration
from .matsuoka import DEFAULT_ARM_EXPLORATION, MatsuokaOscillator
from .mujoco_world import MujocoWorld  # needs the mujoco package only when built
from .simulator import INTEGRATORS, JOINT_LIMIT_MODES, Observation, SensorNoise, Simulator

__all__ = ["Simulator", "MujocoWorld", "SensorNoise", "Observation", "MatsuokaOscillator", "DEFAULT_ARM_EXPLORATION",
           "scaled_exploration", "exploration_ranges", "joint_coverage", "INTEGRATORS", "JOINT_LIMIT_MODES"]
