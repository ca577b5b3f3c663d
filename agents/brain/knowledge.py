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

__all__ = ["KNOWLEDGE_N_MAX", "fit_knowledge_model", "knowledge_grid", "policy_knowledge_model"]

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


def knowledge_grid(
    model: GaussianProcess | None,
    bounds: np.ndarray,
    nx: int,
    ny: int,
    std: bool,
) -> tuple[np.ndarray, np.ndarray | None]:
    """A knowledge map: the model's mean (and latent std if ``std``) on an nx × ny grid.

    The grid spans ``bounds`` = [[x_lo, x_hi], [y_lo, y_hi]] with both ends included; the arrays
    have shape (ny, nx), row j at y_j. Without a model, mean 0 and std 1 (the prior, asked for
    or not). The mean alone of a 2-D ``GaussianProcess`` comes from the kernel's separability
    (``predict_mean_grid``: two small exponentials and a product instead of nx·ny·n), equal to
    ``predict`` to rounding; any other model is asked point by point.
    """
    xs = np.linspace(bounds[0][0], bounds[0][1], nx)
    ys = np.linspace(bounds[1][0], bounds[1][1], ny)
    if model is None:
        return np.zeros((ny, nx)), np.ones((ny, nx))
    if not std and isinstance(model, GaussianProcess) and model.X_.shape[1] == 2:
        return model.predict_mean_grid(xs, ys).T, None
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    if std:
        mean, sd = model.predict(pts, return_std=True)
        return np.asarray(mean).reshape(ny, nx), np.maximum(np.asarray(sd), 0.0).reshape(ny, nx)
    return np.asarray(model.predict(pts)).reshape(ny, nx), None
