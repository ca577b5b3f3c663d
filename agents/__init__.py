"""The robot: the asyncio runtime (``agents.robot``) around pure policies (``agents.brain``).

Never imports ``scenarios``: a robot cannot see the ground truth.
"""

from agents.policies import POLICIES, PolicyError, make_policy, policy_names
from agents.robot import Robot, RobotConfig, RobotStats, leg_samples

__all__ = [
    "POLICIES",
    "PolicyError",
    "Robot",
    "RobotConfig",
    "RobotStats",
    "leg_samples",
    "make_policy",
    "policy_names",
]
