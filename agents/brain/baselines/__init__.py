"""Baseline search policies, all behind the one ``Policy`` interface.

- ``RandomWalkPolicy`` (``random-walk``): correlated random walk, wrapped-normal turns.
- ``LevyWalkPolicy`` (``levy-walk``): truncated power-law flights split into legs ≤ V·T.
- ``ExhaustivePolicy`` (``exhaustive``): boustrophedon sweep of the robot's part of the arena.
- ``PSOPolicy`` (``pso``): particle-swarm source seeking over the shared observations.

Each is pure and synchronous, built from plain values, and deterministic given the seed: every
random draw comes from ``transport.rng.keyed_rng(seed, "policy", name, robot, decision_index)``.
"""

from agents.brain.baselines._common import reflect_step
from agents.brain.baselines.exhaustive import ExhaustivePolicy, boustrophedon, partition
from agents.brain.baselines.levy_walk import (
    LevyWalkPolicy,
    truncated_pareto_cdf,
    truncated_pareto_ppf,
)
from agents.brain.baselines.pso import PSOPolicy
from agents.brain.baselines.random_walk import RandomWalkPolicy

__all__ = [
    "ExhaustivePolicy",
    "LevyWalkPolicy",
    "PSOPolicy",
    "RandomWalkPolicy",
    "boustrophedon",
    "partition",
    "reflect_step",
    "truncated_pareto_cdf",
    "truncated_pareto_ppf",
]
