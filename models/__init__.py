"""The shared model: target motion, bearings, EKF, cost, safety layer, bounds, scenarios.

``models`` imports neither ``planners`` nor ``compare``.
"""

from .cost import CostModel
from .ekf import EKF, Belief
from .errors import InputError, ScenarioError
from .scenario import Scenario, Threat
from .scenario_files import load_scenario, shipped_scenarios

__all__ = [
    "Belief",
    "CostModel",
    "EKF",
    "InputError",
    "Scenario",
    "ScenarioError",
    "Threat",
    "load_scenario",
    "shipped_scenarios",
]
