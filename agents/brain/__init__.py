"""The robot's brain: pure, synchronous policies and the models behind them."""

from agents.brain.acquisition import (
    AcquisitionResult,
    expected_source,
    maximize_acquisition,
    path_gain,
    pseudo_inputs,
    source_term,
)
from agents.brain.bayes_swarm import BayesSwarmPolicy, arena_gp
from agents.brain.downsample import downsample
from agents.brain.first_decision import first_heading_deg, first_waypoint
from agents.brain.gp import GaussianProcess, VarianceModel
from agents.brain.policy import Decision, DecisionState, MotionSpec, Policy

__all__ = [
    "AcquisitionResult",
    "BayesSwarmPolicy",
    "Decision",
    "DecisionState",
    "GaussianProcess",
    "MotionSpec",
    "Policy",
    "VarianceModel",
    "arena_gp",
    "downsample",
    "expected_source",
    "first_heading_deg",
    "first_waypoint",
    "maximize_acquisition",
    "path_gain",
    "pseudo_inputs",
    "source_term",
]
