"""The world: batched simulator, integrators, sensor noise, Matsuoka exploration."""
from .coverage import joint_coverage
from .exploration import exploration_ranges, scaled_exploration
from .matsuoka import DEFAULT_ARM_EXPLORATION, MatsuokaOscillator
from .simulator import INTEGRATORS, JOINT_LIMIT_MODES, Observation, SensorNoise, Simulator

__all__ = ["Simulator", "SensorNoise", "Observation", "MatsuokaOscillator", "DEFAULT_ARM_EXPLORATION",
           "scaled_exploration", "exploration_ranges", "joint_coverage", "INTEGRATORS", "JOINT_LIMIT_MODES"]
