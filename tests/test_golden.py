"""Seeded missions repeat bit for bit across refactors: cases 1-4, seeds 0-2, two placements.

The reference files under ``tests/data/golden/`` were recorded by ``tests/data/golden/record.py``
from the code as it stood before the structure refactor (issue 9), at each case's alpha of then
(0.4, and 0.1 for case 4; given explicitly since the default became ``auto``); case 3 was recorded
again when issue 12 rebuilt its field. Each mission is run again
through the ``swarm`` CLI in one process, and one seed of each case also with ``--processes 2``
(``_runs``), and its result (every
recorded field; fields added since are allowed), its leg trace (``legs.csv``) and its message
log (``messages.csv``) must equal the recording exactly. Both run as processes of their own at
the recordings' numeric platform (``record.PLATFORM_ENV``: numpy and OpenBLAS held to their AVX2
kernels), since the last bit of float64 arithmetic depends on the SIMD kernels a CPU selects.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.data.golden.record import VOLATILE, platform_supported, run

GOLDEN = Path(__file__).resolve().parent / "data" / "golden"
CASES = [p.name for p in sorted(GOLDEN.iterdir()) if p.is_dir()]


def test_golden_set_is_complete() -> None:
    assert [f"case{c}-seed{s}" for c in range(1, 5) for s in range(3)] == CASES


SUPPORTED, WHY_NOT = platform_supported()


def _runs() -> list[tuple[str, int]]:
    """Every recording in one process; one seed per case (a different seed for each case) also
    with ``--processes 2``. That placements agree is tested over more seeds and faults in
    tests/swarm/test_mission.py; here each case's recording is met across processes too."""
    runs = [(name, 0) for name in CASES]
    runs += [(name, 2) for name in CASES if int(name[4]) % 3 == int(name.split("-seed")[1])]
    return runs


def test_every_case_is_run_across_processes_with_one_of_its_seeds() -> None:
    assert sorted(n.split("-")[0] for n, p in _runs() if p == 2) == [
        f"case{c}" for c in range(1, 5)
    ]
    assert sorted(n for n, p in _runs() if p == 0) == CASES


@pytest.mark.slow
@pytest.mark.skipif(not SUPPORTED, reason=WHY_NOT)
@pytest.mark.timeout(300)
@pytest.mark.parametrize(("name", "processes"), _runs())
def test_mission_matches_recording(name: str, processes: int, tmp_path: Path) -> None:
    case, seed = name.split("-seed")
    out = tmp_path / "run"
    # at the alphas they were recorded at (issue 12 made the default auto); exit 0 or it raises
    result = run(case, int(seed), processes, out)
    want = json.loads((GOLDEN / name / "result.json").read_text())
    got = {k: result.get(k, "<missing>") for k in want if k not in VOLATILE}
    assert got == {k: v for k, v in want.items() if k not in VOLATILE}
    for table in ("legs.csv", "messages.csv"):
        assert (out / table).read_text() == (GOLDEN / name / table).read_text(), table
