"""Settings for the whole suite."""

from hypothesis import settings

# Timings belong in the benchmarks (`swarm bench`), not in tests: Hypothesis's per-example
# deadline (200 ms) failed examples that were slow only because the 2-core machine was busy
# (test_every_truncation_is_refused: 290 ms once, 17 ms on the rerun).
settings.register_profile("suite", deadline=None)
settings.load_profile("suite")


def pytest_collection_modifyitems(config, items):
    """Run the tests marked ``slow`` (over ~5 s on 2 cores) first, each group in its own order.

    With ``-n auto --dist worksteal`` (the suite's default, pyproject.toml) a worker that runs
    out of tests takes queued ones from another; when the long tests go first, what is left to
    share at the end is short, so the workers finish together instead of one waiting ~20 s on
    the other's last long test.
    """
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable
