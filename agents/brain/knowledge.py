"""The knowledge model of a robot whose policy has none of its own (the baselines).

The mapping error and the figures ask every robot for its GP of the signal. Bayes-Swarm has one
(``knowledge_model()``); for a policy without one, the runtime fits the same GP Bayes-Swarm would
start from (:func:`agents.brain.bayes_swarm.arena_gp`) to the robot's data, thinned the same way,
so policies are compared on one footing.
"""

from __future__ import annotations

import numpy as np

from agents.brain.bayes_swarm import arena_gp
from agents.brain.downsample import downsample
from agents.brain.gp import GaussianProcess
from agents.brain.policy import MotionSpec, Policy
from transport.geometry import Arena

__all__ = ["KNOWLEDGE_N_MAX", "fit_knowledge_model", "policy_knowledge_model"]

KNOWLEDGE_N_MAX = 400
"""Observations kept (thinned spatially, full resolution near the robot) for the fitted GP."""


def policy_knowledge_model(policy: Policy) -> GaussianProcess | None:
    """The policy's own knowledge model, if it has one and it is ready."""
    own = getattr(policy, "knowledge_model", None)
    return own() if callable(own) else None


def fit_knowledge_model(
    X: np.ndarray,
    y: np.ndarray,
    position: np.ndarray,
    arena: Arena,
    motion: MotionSpec,
    horizon_s: float,
) -> GaussianProcess | None:
    """A GP fitted to ``(X, y)`` with the arena's priors, or None below two observations.

    The data are thinned to :data:`KNOWLEDGE_N_MAX` keeping everything within two steps
    (``2 V T``) of ``position``, so the model depends on where the robot is, too.
    """
    if len(y) < 2:
        return None
    reach = motion.speed_mps * horizon_s
    keep = downsample(X, KNOWLEDGE_N_MAX, position, near_radius_m=2.0 * reach)
    model = arena_gp(arena, motion)
    model.fit(X[keep], y[keep])
    return model
