"""An example third-party package for the Bayes-Swarm framework: one policy, and its tests
written with the framework's testing kit (``docs/testing.md``)."""

from example_pkg.policy import GradientPolicy

__all__ = ["GradientPolicy"]
