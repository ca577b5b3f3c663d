"""Exceptions of the agents package.

Hierarchy::

    AgentError
     └── PolicyError     an unknown policy, a policy parameter it does not take, a bad value,
                         or a class that does not implement the policy interface (a ValueError)

A robot at run time never raises for what it hears: a malformed or hostile message is counted
and dropped (see ``transport.codec.decode``).
"""

from __future__ import annotations

__all__ = ["AgentError", "PolicyError"]


class AgentError(Exception):
    """Base class of every error raised by the ``agents`` package."""


class PolicyError(AgentError, ValueError):
    """An unknown policy name, a parameter the policy does not take, or a bad parameter value.

    Raised by :func:`agents.policies.make_policy` (the CLI and sweeps build robot 0's policy
    first, so this fails before any process starts). The message names the policy and the
    parameter, and lists what is known.
    """
