"""The policy registry: every search policy by name, with what the rest of the framework needs to
know about it, and one way to build it.

Each :class:`PolicyInfo` says what a policy is called in tables and figures (``label``, ``order``,
and which parameters tell two runs of it apart, ``label_params``), which parameters it takes
(read from its constructor, so they are written once), and where its knowledge model comes from.
Sweeps, figures and the robot runtime ask the registry instead of special-casing Bayes-Swarm.

Every policy is built the same way (see :class:`agents.brain.policy.Policy`)::

    cls(arena, motion, *, seed=..., robot=..., n_robots=..., **params)
"""

from __future__ import annotations

import difflib
import inspect
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from agents.brain.baselines import ExhaustivePolicy, LevyWalkPolicy, PSOPolicy, RandomWalkPolicy
from agents.brain.bayes_swarm import BayesSwarmPolicy
from agents.brain.policy import MotionSpec, Policy
from agents.errors import PolicyError
from transport.geometry import Arena

__all__ = [
    "POLICIES",
    "PolicyInfo",
    "get_policy",
    "make_policy",
    "policy_names",
    "register_policy",
]

BUILD_ARGUMENTS = ("arena", "motion", "seed", "robot", "n_robots")
"""What the framework passes to every policy; everything else a constructor takes is a
parameter of the policy."""


@dataclass(frozen=True)
class PolicyInfo:
    """A registered policy and what the framework knows about it.

    Attributes:
        name: the name used in scenario files, flags and results (``bayes-swarm``).
        cls: the class, built as ``cls(arena, motion, *, seed, robot, n_robots, **params)``.
        label: its name in tables and figures.
        order: where it goes in tables and figures (smaller first).
        label_params: parameters whose values tell runs apart in a label (``α=0.1``).
        description: one line for ``swarm policies``.
    """

    name: str
    cls: type
    label: str
    order: int = 100
    label_params: tuple[str, ...] = ()
    description: str = ""
    _defaults: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        sig = inspect.signature(self.cls)
        missing = [a for a in BUILD_ARGUMENTS if a not in sig.parameters]
        if missing:
            raise PolicyError(
                f"policy {self.name!r}: {self.cls.__qualname__} must accept "
                f"{', '.join(BUILD_ARGUMENTS)} (missing {', '.join(missing)})"
            )
        if not callable(getattr(self.cls, "decide", None)):
            raise PolicyError(
                f"policy {self.name!r}: {self.cls.__qualname__} has no decide(state) method"
            )
        defaults = {
            n: (None if p.default is inspect.Parameter.empty else p.default)
            for n, p in sig.parameters.items()
            if n not in BUILD_ARGUMENTS and p.kind is not inspect.Parameter.VAR_KEYWORD
        }
        object.__setattr__(self, "_defaults", defaults)

    @property
    def params(self) -> dict[str, Any]:
        """The parameters it takes, with their defaults (None: no default, or computed)."""
        return dict(self._defaults)

    def takes(self, param: str) -> bool:
        """Whether the policy takes parameter ``param``."""
        return param in self._defaults

    @property
    def knowledge(self) -> str:
        """Where the robot's knowledge model comes from: ``"own"`` (the policy's
        ``knowledge_model()``) or ``"fitted"`` (the runtime fits a GP to the robot's data)."""
        return "own" if callable(getattr(self.cls, "knowledge_model", None)) else "fitted"

    def run_label(self, params: Mapping[str, Any]) -> str:
        """``Bayes-Swarm α=0.1``: the label with the values of ``label_params`` given."""
        shown = [
            f"{_SYMBOLS.get(p, p)}={params[p]:g}"
            if isinstance(params.get(p), int | float)
            else f"{_SYMBOLS.get(p, p)}={params[p]}"
            for p in self.label_params
            if params.get(p) is not None
        ]
        return " ".join([self.label, *shown])


_SYMBOLS = {"alpha": "α", "lane_spacing_m": "lanes"}

POLICIES: dict[str, PolicyInfo] = {}
"""The registry, by name."""


def register_policy(info: PolicyInfo) -> PolicyInfo:
    """Add a policy to the registry (its name must be new).

    Raises:
        PolicyError: the name is taken.
    """
    if info.name in POLICIES and POLICIES[info.name].cls is not info.cls:
        raise PolicyError(f"a policy named {info.name!r} is already registered")
    POLICIES[info.name] = info
    return info


for _info in (
    PolicyInfo(
        "bayes-swarm",
        BayesSwarmPolicy,
        "Bayes-Swarm",
        order=0,
        label_params=("alpha",),
        description="GP knowledge model; source seeking vs knowledge gain (Ghassemi 2019)",
    ),
    PolicyInfo(
        "exhaustive",
        ExhaustivePolicy,
        "exhaustive",
        order=10,
        label_params=("lane_spacing_m",),
        description="boustrophedon sweep of each robot's share of the arena",
    ),
    PolicyInfo(
        "pso",
        PSOPolicy,
        "PSO",
        order=20,
        description="particle-swarm source seeking over the shared observations",
    ),
    PolicyInfo(
        "levy-walk",
        LevyWalkPolicy,
        "Lévy walk",
        order=30,
        description="truncated power-law flights",
    ),
    PolicyInfo(
        "random-walk",
        RandomWalkPolicy,
        "random walk",
        order=40,
        description="correlated random walk",
    ),
):
    register_policy(_info)


def policy_names() -> list[str]:
    """The registered policy names, sorted."""
    return sorted(POLICIES)


def get_policy(name: str) -> PolicyInfo:
    """The registry entry of ``name``.

    Raises:
        PolicyError: unknown name (with a did-you-mean and the known names).
    """
    info = POLICIES.get(name)
    if info is None:
        close = difflib.get_close_matches(str(name), POLICIES, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise PolicyError(f"unknown policy {name!r}{hint}; known: {', '.join(policy_names())}")
    return info


def make_policy(
    name: str,
    arena: Arena,
    motion: MotionSpec,
    *,
    seed: int = 0,
    robot: int = 0,
    n_robots: int = 1,
    params: Mapping[str, Any] | None = None,
) -> Policy:
    """Build one robot's policy.

    Raises:
        PolicyError: unknown name, a parameter the policy does not take (with the ones it
            takes), or a value out of its range.
    """
    info = get_policy(name)
    params = dict(params or {})
    unknown = [k for k in params if not info.takes(k)]
    if unknown:
        known = sorted(info.params)
        close = difflib.get_close_matches(unknown[0], known, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise PolicyError(
            f"policy {name!r} takes no parameter {unknown[0]!r}{hint}; it takes: "
            f"{', '.join(known) or 'none'}"
        )
    try:
        return info.cls(arena, motion, seed=seed, robot=robot, n_robots=n_robots, **params)
    except TypeError as exc:
        raise PolicyError(f"policy {name!r}: bad parameter ({exc})") from exc
    except ValueError as exc:  # a known parameter with a value out of its range
        raise PolicyError(f"policy {name!r}: {exc}") from exc
