"""Settings for the whole suite."""

from hypothesis import settings

# Timings belong in the benchmarks (`swarm bench`), not in tests: Hypothesis's per-example
# deadline (200 ms) failed examples that were slow only because the 2-core machine was busy
# (test_every_truncation_is_refused: 290 ms once, 17 ms on the rerun).
settings.register_profile("suite", deadline=None)
settings.load_profile("suite")
