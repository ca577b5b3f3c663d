"""Seeded missions repeat bit for bit across refactors: cases 1-4, seeds 0-2, two placements.

The reference files under ``tests/data/golden/`` were recorded by ``tests/data/golden/record.py``
from the code as it stood before the structure refactor (issue 9), at each case's alpha of then
(0.4, and 0.1 for case 4; given explicitly since the default became ``auto``); case 3 was recorded
again when issue 12 rebuilt its field. Each mission is run again
through the ``swarm`` CLI, in one process and with ``--processes 2``, and its result (every
recorded field; fields added since are allowed), its leg trace (``legs.csv``) and its message
log (``messages.csv``) must equal the recording exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from swarm.cli import main
from tests.data.golden.record import ALPHAS, VOLATILE

GOLDEN = Path(__file__).resolve().parent / "data" / "golden"
CASES = [p.name for p in sorted(GOLDEN.iterdir()) if p.is_dir()]


def test_golden_set_is_complete() -> None:
    assert [f"case{c}-seed{s}" for c in range(1, 5) for s in range(3)] == CASES


@pytest.mark.timeout(300)
@pytest.mark.parametrize("processes", [0, 2])
@pytest.mark.parametrize("name", CASES)
def test_mission_matches_recording(name: str, processes: int, tmp_path: Path, capsys) -> None:
    case, seed = name.split("-seed")
    out = tmp_path / "run"
    argv = ["run", case, "--seed", seed, "--processes", str(processes), "--quiet"]
    argv += ["--alpha", ALPHAS[case]]  # the defaults they were recorded at (issue 12: now auto)
    status = main([*argv, "--out", str(out), "--json"])
    assert status == 0
    result = json.loads(capsys.readouterr().out)
    want = json.loads((GOLDEN / name / "result.json").read_text())
    got = {k: result.get(k, "<missing>") for k in want if k not in VOLATILE}
    assert got == {k: v for k, v in want.items() if k not in VOLATILE}
    for table in ("legs.csv", "messages.csv"):
        assert (out / table).read_text() == (GOLDEN / name / table).read_text(), table
