"""The policy registry: policy names to constructors, all built from plain values.

``swarm`` builds each robot's policy through :func:`make_policy` so that Bayes-Swarm and every
baseline run through the same runtime, transport and referee.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from agents.brain.baselines import ExhaustivePolicy, LevyWalkPolicy, PSOPolicy, RandomWalkPolicy
from agents.brain.bayes_swarm import BayesSwarmPolicy
from agents.brain.policy import MotionSpec, Policy
from agents.errors import PolicyError
from transport.geometry import Arena

__all__ = ["POLICIES", "PolicyError", "make_policy", "policy_names"]


Factory = Callable[..., Policy]


def _bayes_swarm(
    arena: Arena,
    motion: MotionSpec,
    *,
    alpha: float,
    n_max: int,
    seed: int,
    robot: int,
    n_robots: int,
    params: Mapping[str, Any],
) -> Policy:
    return BayesSwarmPolicy(arena, motion, alpha=alpha, n_max=n_max, seed=seed, **params)


def _baseline(cls: type) -> Factory:
    """A factory for a baseline: alpha and n_max are Bayes-Swarm's and ignored."""

    def factory(
        arena: Arena,
        motion: MotionSpec,
        *,
        alpha: float,
        n_max: int,
        seed: int,
        robot: int,
        n_robots: int,
        params: Mapping[str, Any],
    ) -> Policy:
        return cls(arena, motion, seed=seed, robot=robot, n_robots=n_robots, **params)

    factory.__name__ = f"_{cls.name.replace('-', '_')}"
    return factory


POLICIES: dict[str, Factory] = {
    "bayes-swarm": _bayes_swarm,
    "random-walk": _baseline(RandomWalkPolicy),
    "levy-walk": _baseline(LevyWalkPolicy),
    "exhaustive": _baseline(ExhaustivePolicy),
    "pso": _baseline(PSOPolicy),
}


def policy_names() -> list[str]:
    """The registered policy names, sorted."""
    return sorted(POLICIES)


def make_policy(
    name: str,
    arena: Arena,
    motion: MotionSpec,
    *,
    alpha: float = 0.4,
    n_max: int = 400,
    seed: int = 0,
    robot: int = 0,
    n_robots: int = 1,
    params: Mapping[str, Any] | None = None,
) -> Policy:
    """Build one robot's policy.

    Raises:
        PolicyError: unknown name, or a parameter the policy does not accept.
    """
    factory = POLICIES.get(name)
    if factory is None:
        raise PolicyError(f"unknown policy {name!r}; known: {', '.join(policy_names())}")
    try:
        return factory(
            arena,
            motion,
            alpha=alpha,
            n_max=n_max,
            seed=seed,
            robot=robot,
            n_robots=n_robots,
            params=dict(params or {}),
        )
    except TypeError as exc:
        raise PolicyError(f"policy {name!r}: bad parameter ({exc})") from exc
    except ValueError as exc:  # a known parameter with a value out of its range
        raise PolicyError(f"policy {name!r}: {exc}") from exc
