"""The Rerun view: recordings read back with Rerun's own API match the run's files, replay shows
the same mission, and attaching a viewer (in-process, or over a hub to a two-process mission)
changes no result."""

from __future__ import annotations

import asyncio
import csv
import json
import math
import socket
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from swarm.cli import main
from swarm.mission import assemble_result, run_mission
from swarm.mission.placement import SpawnedWorkers
from swarm.view.session import attach, replay, run_viewed
from tests.swarm.conftest import make_spec
from tests.swarm.rrd import blueprint_count, read_rrd
from transport.bus import BusConfig
from transport.geometry import Track

TOL = 1e-8  # Rerun stores mission_time as integer nanoseconds


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _legs(folder: Path) -> dict[int, list[tuple[float, float, tuple, tuple]]]:
    out: dict[int, list] = {}
    with (folder / "legs.csv").open() as fh:
        for r in csv.DictReader(fh):
            a = (float(r["x0_m"]), float(r["y0_m"]))
            b = (float(r["x1_m"]), float(r["y1_m"]))
            leg = (float(r["t_start_s"]), float(r["t_end_s"]), a, b)
            out.setdefault(int(r["robot"]), []).append(leg)
    return out


def _times(rows) -> list[float]:
    """The times of an entity's rows (static rows, e.g. a series' style, left out)."""
    return [t for t, _ in rows if t is not None]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, Path, dict]:
    """``swarm run case2 --fault loss=0.3 --record FILE --out DIR --snapshot-at 10``."""
    tmp = tmp_path_factory.mktemp("view")
    rrd, out = tmp / "live.rrd", tmp / "run"
    argv = ["run", "case2", "--seed", "1", "--fault", "loss=0.3", "--snapshot-at", "10",
            "--record", str(rrd), "--out", str(out), "--quiet", "--json"]  # fmt: skip
    assert main(argv) == 0
    return rrd, out, json.loads((out / "result.json").read_text())


def test_a_recording_reads_back_as_the_run_files_say(recorded) -> None:
    rrd, out, result = recorded
    d = read_rrd(rrd)
    n = result["robots"]
    legs = _legs(out)
    assert blueprint_count(rrd) >= 1
    for i in range(n):
        for part in ("position", "path", "plan", "observations", "x_star", "knowledge/std",
                     "knowledge/mean", "series/decisions", "series/g", "series/h",
                     "series/alpha"):  # fmt: skip
            assert f"robots/{i}/{part}" in d, (i, part)
        # One Plan per leg, broadcast at its start; the path grows at each later leg's start.
        assert _times(d[f"robots/{i}/plan"]) == pytest.approx([lg[0] for lg in legs[i]], abs=TOL)
        assert _times(d[f"robots/{i}/path"]) == pytest.approx(
            [lg[0] for lg in legs[i][1:]], abs=TOL
        )
        # One decision-series point per decision the result counts.
        assert len(_times(d[f"robots/{i}/series/decisions"])) == result["decisions"][i]
        # The robot ends where the referee's legs put it at the end.
        t_last, row = d[f"robots/{i}/position"][-1]
        assert t_last == pytest.approx(result["t_end_s"], abs=TOL)
        np.testing.assert_allclose(
            row["Points2D:positions"][0], Track(legs[i]).position_at(result["t_end_s"]),
            atol=1e-6,  # float32 in the recording
        )  # fmt: skip
        # Knowledge at the snapshot time and at the end.
        assert _times(d[f"robots/{i}/knowledge/std"]) == pytest.approx(
            [10.0, result["t_end_s"]], abs=TOL
        )
    assert sum(len(d[f"robots/{i}/plan"]) for i in range(n)) == result["messages_sent"]
    assert d["radio/sent"][-1][1]["Scalars:scalars"] == [float(result["messages_sent"])]
    # Drops per cause: the last count of each cause is the result's.
    dropped = {e.split("/")[-1]: rows[-1][1]["Scalars:scalars"][0]
               for e, rows in d.items() if e.startswith("radio/dropped/")}  # fmt: skip
    assert dropped == {k: float(v) for k, v in result["dropped_by_cause"].items() if v}
    # The referee's end, where the finder was.
    (t_end, end), = d["referee/end"]  # fmt: skip
    assert t_end == pytest.approx(result["t_end_s"], abs=TOL)
    assert end["Points2D:labels"] == [f"found by robot {result['found_by']}"]
    texts = [row["TextLog:text"][0] for _t, row in d["log"]]
    assert texts[0].startswith("start: case2 · bayes-swarm α=auto · seed 1 · 5 robots")
    # Every sample a robot broadcast is shown, each at the time it was broadcast.
    for i in range(n):
        shown = len(d[f"robots/{i}/observations"][-1][1]["Points2D:positions"])
        assert 0 < shown <= sum(1 for _ in legs[i]) * 11


def test_the_run_folder_has_the_decisions_and_the_knowledge_maps(recorded) -> None:
    _rrd, out, result = recorded
    with (out / "decisions.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    per = Counter(int(r["robot"]) for r in rows)
    assert [per[i] for i in range(result["robots"])] == result["decisions"]
    first = [r for r in rows if r["decision"] == "0.0"]
    assert len(first) == result["robots"] and all(r["g"] == "" for r in first)  # Alg. 1: no g
    # The adaptive α: none at Alg. 1's fan-out, then the α each decision chose, in [0, 1].
    assert all(r["alpha"] == "" for r in first)
    chosen = [float(r["alpha"]) for r in rows if r["decision"] != "0.0"]
    assert chosen and all(0.0 <= a <= 1.0 for a in chosen) and 1.0 in chosen  # a verifier
    with np.load(out / "knowledge.npz") as z:
        assert sorted(set(z["t"].tolist())) == pytest.approx([10.0, result["t_end_s"]])
        assert z["mean"].shape == z["std"].shape == (2 * result["robots"], 100, 100)
        np.testing.assert_allclose(z["bounds"], [[0.0, 2.4], [0.0, 2.4]])


def test_replay_of_the_folder_shows_the_same_mission(recorded, tmp_path: Path) -> None:
    rrd, out, result = recorded
    viewer, counts = replay(out, sink_options={"record": tmp_path / "replay.rrd"})
    viewer.close()
    live, again = read_rrd(rrd), read_rrd(tmp_path / "replay.rrd")
    assert set(again) == set(live)
    assert counts["legs"] == sum(len(v) for v in _legs(out).values())
    assert counts["maps"] == 2 * result["robots"]
    for e in live:
        if e.endswith(("/plan", "/path", "/series/decisions", "/series/g", "/knowledge/std")):
            assert _times(again[e]) == pytest.approx(_times(live[e]), abs=TOL), e
        if e.endswith("/position"):
            assert again[e][-1][1]["Points2D:positions"] == live[e][-1][1]["Points2D:positions"]
    # Replayed observations are the simulator's readings, recomputed from the seed: the ones
    # a robot broadcast (live) are the first of those it sensed (replay also has the last leg).
    # Live ones went through the compact codec: positions and values quantised to 16 bits.
    for i in range(result["robots"]):
        seen = live[f"robots/{i}/observations"][-1][1]
        redone = again[f"robots/{i}/observations"][-1][1]
        k = len(seen["Points2D:positions"])
        np.testing.assert_allclose(
            np.array(redone["Points2D:positions"][:k]), np.array(seen["Points2D:positions"]),
            atol=2.4 / 65535,
        )  # fmt: skip
        rgb = lambda c: np.array([(v >> 24, (v >> 16) & 255, (v >> 8) & 255) for v in c])  # noqa: E731
        diff = np.abs(rgb(redone["Points2D:colors"][:k]) - rgb(seen["Points2D:colors"]))
        assert diff.max() <= 2


def test_replay_refuses_what_is_not_a_run_folder(tmp_path: Path, capsys) -> None:
    assert main(["view", str(tmp_path), "--record", str(tmp_path / "x.rrd")]) == 2
    assert "not a run folder (no result.json)" in capsys.readouterr().err
    assert main(["view"]) == 2
    assert "give a run folder" in capsys.readouterr().err
    assert main(["run", "case2", "--record", str(tmp_path / "x.txt")]) == 2
    assert "--record must name an .rrd file" in capsys.readouterr().err


def test_run_view_serves_the_web_viewer_and_prints_its_address(tmp_path: Path, capsys) -> None:
    web, grpc = _free_port(), _free_port()
    argv = ["run", "case2", "--seed", "1", "--view", "--view-for", "0.5", "--web-port", str(web),
            "--grpc-port", str(grpc), "--quiet", "--json"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["success"] is True  # stdout: the result only
    assert f"viewer: open http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}" in (
        out.err
    )
    assert main(["run", "case2", "--view-for", "3"]) == 2
    assert "--view-for and --viewer go with --view" in capsys.readouterr().err


async def test_a_wall_clock_mission_is_recorded_on_mission_time(tmp_path: Path) -> None:
    spec = make_spec("case2", seed=1)
    from swarm.mission.spec import MissionSpec

    spec = MissionSpec(scenario=spec.scenario, run=spec.run, faults=spec.faults, clock="wall",
                       speed=25.0)  # fmt: skip
    out, viewer = await run_viewed(spec, 0, sink_options={"record": tmp_path / "w.rrd"})
    viewer.close()
    result = assemble_result(out)
    d = read_rrd(tmp_path / "w.rrd")
    assert sum(len(d[f"robots/{i}/plan"]) for i in range(5)) == result.messages_sent
    (t_end, _), = d["referee/end"]  # fmt: skip
    assert math.isclose(t_end, result.t_end_s, abs_tol=TOL)  # mission seconds, not wall time


async def test_an_in_process_viewer_changes_nothing(tmp_path: Path) -> None:
    plain = assemble_result(await run_mission(make_spec("case2", seed=3))).comparable()
    spec = make_spec("case2", seed=3)
    out, viewer = await run_viewed(spec, 0, sink_options={"record": tmp_path / "v.rrd"})
    viewer.close()
    assert assemble_result(out).comparable() == plain
    d = read_rrd(tmp_path / "v.rrd")
    assert sum(len(d[f"robots/{i}/plan"]) for i in range(5)) == assemble_result(out).messages_sent


async def test_a_viewer_attached_over_the_hub_of_a_two_process_mission_changes_nothing(
    tmp_path: Path,
) -> None:
    plain = assemble_result(await run_mission(make_spec("case2", seed=2))).comparable()
    spec = make_spec("case2", seed=2)
    hub = [f"tcp/127.0.0.1:{_free_port()}"]
    following: list[asyncio.Future] = []

    def start_viewer(_run: str, endpoints: list[str]) -> None:
        # The hub is up, the workers are not: they take seconds to spawn and join, and the
        # clock starts only once they all have, so the viewer subscribes before any message.
        following.append(asyncio.ensure_future(attach(
            endpoints, spec.run, spec.scenario, sink_options={"record": tmp_path / "hub.rrd"},
        )))  # fmt: skip

    out = await asyncio.wait_for(
        run_mission(spec, SpawnedWorkers(2, hub=BusConfig.hub(hub)), on_start=start_viewer), 180
    )
    viewer, seen = await asyncio.wait_for(following[0], 60)
    viewer.close()
    result = assemble_result(out)
    assert out.processes == 2
    assert result.comparable() == plain
    assert seen["plans"] == result.messages_sent and seen["ends"] == 1
    assert seen["legs"] == sum(len(t.legs) for t in out.simulator.tracks.values())
    d = read_rrd(tmp_path / "hub.rrd")
    counts = Counter(e.split("/")[1] for e in d if e.startswith("robots/") and e.count("/") > 1)
    assert sorted(counts) == [str(i) for i in range(5)]
    (t_end, _), = d["referee/end"]  # fmt: skip
    assert math.isclose(t_end, result.t_end_s, abs_tol=TOL)
