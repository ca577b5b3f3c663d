"""The robot: the asyncio runtime (``agents.robot``) around pure policies (``agents.brain``).

Never imports ``scenarios``: a robot cannot see the ground truth. Names are loaded on first use
(PEP 562), so that importing the pure brain (``agents.brain``) never imports the runtime, Zenoh
or asyncio.
"""

from __future__ import annotations

from transport.lazy import lazy_exports as _lazy_exports

_EXPORTS: dict[str, str] = {
    "POLICIES": "agents.policies",
    "AgentError": "agents.errors",
    "PolicyError": "agents.errors",
    "Robot": "agents.robot",
    "RobotConfig": "agents.config",
    "RobotStats": "agents.robot",
    "make_policy": "agents.policies",
    "pin_one_blas_thread": "agents.blas",
    "policy_names": "agents.policies",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS, globals())
