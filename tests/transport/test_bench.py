"""The transport benchmark's virtual-clock measurement runs and counts what it claims."""

from __future__ import annotations

import pytest

from transport.bench import bench_virtual_clock


@pytest.mark.timeout(120)
def test_the_clock_bench_measures_grants_and_single_releases():
    batched = bench_virtual_clock(n_participants=6, processes=2, events=120)
    single = bench_virtual_clock(n_participants=6, processes=2, events=120, batch="off")
    for out in (batched, single):
        assert out["events"] == 120 and out["reason"] == "finished"
        assert out["ms_per_event"] > 0 and out["events_per_s"] > 0
    # placed in blocks of 3, one host releases several of its own in a row within a grant
    assert batched["batched"] > 0 and batched["batches"] > 0
    assert single["batched"] == single["batches"] == 0
    with pytest.raises(ValueError, match="batch"):
        bench_virtual_clock(n_participants=2, processes=2, events=4, batch="some")
