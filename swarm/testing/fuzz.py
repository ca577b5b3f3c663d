"""Random missions, and whether each repeats wherever its robots run.

On the virtual clock a seeded mission must give the same result, traces and maps in one process
and across any number of them. The tests of the suite check that for chosen settings; this
module draws settings at random (scenario or generated field, swarm size, policy, α, time
limit, and a mix of radio faults and crashes) so that the combinations nobody thought of get
checked too:

- :func:`random_mission`: one mission's ``swarm run`` options, drawn from a seed (the same seed
  always gives the same options);
- :func:`placement_diff`: run a mission with each ``--processes`` value as a ``swarm run``
  child, and compare each folder with the first one's (:func:`~swarm.testing.run_diff`);
- ``python -m swarm.testing.fuzz --minutes 10 --out DIR [--robots 10-40] [--t-max 30-100]``:
  a campaign, one random mission after another until the time is up; each mission that
  differs is kept in ``DIR`` with its command lines and the differences.

A campaign of this kind (a throwaway script that compared results only) found two defects
(``docs/performance.md``, Round 10). Give your own
policy with ``policies=["my_pkg.module:MyPolicy"]`` (or ``--policy`` on the command line).
"""

from __future__ import annotations

import argparse
import json
import random
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.cli.argtypes import NONNEG_FLOAT, NONNEG_INT, POSITIVE_FLOAT, POSITIVE_INT

__all__ = ["FAULT_KINDS", "RandomMission", "placement_diff", "random_mission"]

FAULT_KINDS = ("latency", "jitter", "loss", "burst", "range", "partition", "blackout", "crash")
"""The faults :func:`random_mission` draws from (``docs/faults.md``)."""

SCENARIOS = ("case1", "case2", "case3", "case4", "gen:small", "gen:medium")
"""The default scenarios: the paper's cases, and generated fields (``gen:FAMILY`` gets a random
field seed of that family)."""

POLICIES = ("bayes-swarm", "bayes-swarm", "bayes-swarm", "exhaustive", "pso", "levy-walk",
            "random-walk")  # fmt: skip
"""The default policies (Bayes-Swarm three times as often as each baseline)."""


@dataclass(frozen=True)
class RandomMission:
    """One mission drawn by :func:`random_mission`.

    Attributes:
        seed: the draw's seed.
        args: the options of ``swarm run``, the scenario first (no placement, no output).
    """

    seed: int
    args: tuple[str, ...]

    def __str__(self) -> str:
        return shlex.join(["swarm", "run", *self.args])


def _ids(ids: Sequence[int]) -> str:
    return ",".join(str(i) for i in sorted(ids))


def _window(rng: random.Random, t_max: float) -> str:
    t0 = round(rng.uniform(0.0, 0.8 * t_max), 1)
    if rng.random() < 0.2:
        return f"{t0:g}:inf"
    return f"{t0:g}:{round(rng.uniform(t0 + 1.0, t_max + 10.0), 1):g}"


def _faults(
    rng: random.Random, kinds: Sequence[str], n: int, t_max: float, side: float
) -> list[str]:
    """A few faults: each kind picked with probability 1/3, and a latency in half the missions
    (it is what turns the parallel schedule on)."""
    out: list[str] = []
    picked = [k for k in kinds if rng.random() < 1 / 3]
    if "latency" in kinds and "latency" not in picked and rng.random() < 0.5:
        picked.append("latency")
    if "jitter" in picked and "latency" not in picked:
        picked.append("latency")  # jitter spreads a latency
    for kind in picked:
        if kind == "latency":
            out.append(f"latency={rng.uniform(0.02, 0.5):.3f}")
        elif kind == "jitter":
            out.append(f"jitter={rng.uniform(0.01, 0.3):.3f}")
        elif kind == "loss":
            out.append(f"loss={rng.choice([rng.uniform(0.0, 0.6), 1.0]):.3f}")
        elif kind == "burst":
            out.append(f"burst={rng.uniform(0.01, 0.3):.3f},{rng.uniform(0.1, 0.9):.3f}")
        elif kind == "range":
            out.append(f"range={side * rng.uniform(0.05, 1.0):.3f}")
        elif kind == "partition" and n > 1:
            ids = rng.sample(range(n), n)
            cut = rng.randint(1, n - 1)
            out.append(f"partition={_ids(ids[:cut])}|{_ids(ids[cut:])}@{_window(rng, t_max)}")
        elif kind == "blackout":
            ids = rng.sample(range(n), rng.randint(1, max(1, n // 2)))
            out.append(f"blackout={_ids(ids)}@{_window(rng, t_max)}")
        elif kind == "crash":
            # often two at one time (simultaneous deaths once raced), sometimes every robot
            count = n if rng.random() < 0.1 else rng.choice([1, 1, 2])
            same = round(rng.uniform(0.5, t_max - 0.5), 2)
            for r in rng.sample(range(n), min(count, n)):
                t = same if rng.random() < 0.5 else round(rng.uniform(0.5, t_max - 0.5), 2)
                out.append(f"crash={r}@{t:g}")
    return out


def random_mission(
    seed: int,
    *,
    scenarios: Sequence[str] = SCENARIOS,
    policies: Sequence[str] = POLICIES,
    robots: tuple[int, int] = (2, 8),
    t_max: tuple[float, float] = (30.0, 150.0),
    faults: Sequence[str] = FAULT_KINDS,
) -> RandomMission:
    """The ``swarm run`` options of one random mission, drawn from ``seed``.

    Args:
        seed: the draw's seed; the same seed and arguments always give the same mission.
        scenarios: built-in or file scenarios to pick from; ``gen:FAMILY`` picks a generated
            field of that family with a random field seed.
        policies: policy names or import paths to pick from (a Bayes-Swarm policy also gets a
            random α: ``auto``, or a fixed one, in half the missions).
        robots: the smallest and largest swarm size.
        t_max: the shortest and longest time limit, s.
        faults: the fault kinds to draw from (:data:`FAULT_KINDS`).

    Returns:
        The mission.

    Raises:
        ValueError: an empty choice, a range with its ends swapped, an unknown fault kind.
    """
    from scenarios import load_scenario

    unknown = sorted(set(faults) - set(FAULT_KINDS))
    if unknown:
        raise ValueError(f"faults: unknown kind {unknown[0]!r} (kinds: {', '.join(FAULT_KINDS)})")
    if not scenarios or not policies:
        raise ValueError("scenarios and policies must each name at least one")
    if not (1 <= robots[0] <= robots[1]) or not (0 < t_max[0] <= t_max[1]):
        raise ValueError(f"robots {robots} and t_max {t_max} must be (low, high) ranges")
    rng = random.Random(f"swarm.testing.fuzz/{seed}")
    scenario = rng.choice(list(scenarios))
    if scenario.startswith("gen:") and scenario.count(":") == 1:
        scenario = f"{scenario}:{rng.randint(0, 999)}"
    bounds = load_scenario(scenario).arena.bounds
    side = min(hi - lo for lo, hi in bounds)
    n = rng.randint(*robots)
    limit = round(rng.uniform(*t_max), 1)
    policy = rng.choice(list(policies))
    args = [scenario, "--robots", str(n), "--seed", str(rng.randint(0, 10**6)), "--t-max",
            f"{limit:g}", "--policy", policy]  # fmt: skip
    if policy == "bayes-swarm" and rng.random() < 0.5:
        args += ["--alpha", rng.choice(["auto", "0", "0.1", "0.4", f"{rng.random():.3f}"])]
    for fault in _faults(rng, faults, n, limit, side):
        args += ["--fault", fault]
    return RandomMission(seed, tuple(args))


def placement_diff(
    mission: RandomMission | Sequence[str],
    processes: Sequence[int] = (0, 2),
    *,
    root: str | Path,
    timeout_s: float = 900.0,
) -> list[str]:
    """Run ``mission`` once per ``--processes`` value and compare the folders with the first.

    Each run is a ``swarm run`` child of its own (``--out root/processes-N``), with this
    process's environment and import paths (:func:`~swarm.testing.procs.swarm_env`).

    Args:
        mission: a :class:`RandomMission`, or ``swarm run`` options (the scenario first).
        processes: the placements, the reference first (0: one process).
        root: a folder for the runs' folders (created; a run's folder must not exist yet).
        timeout_s: per run.

    Returns:
        ``"processes N: <run_diff line>"`` lines; empty when every placement computed the same.

    Raises:
        RuntimeError: a run failed or ran past ``timeout_s`` (its command and stderr's end).
    """
    from swarm.testing.compare import run_diff
    from swarm.testing.procs import swarm_env

    args = list(mission.args if isinstance(mission, RandomMission) else mission)
    base = Path(root)
    base.mkdir(parents=True, exist_ok=True)
    folders = []
    for p in processes:
        out = base / f"processes-{p}"
        cmd = [sys.executable, "-m", "swarm.cli", "run", *args, "--processes", str(p),
               "--out", str(out), "--quiet", "--json"]  # fmt: skip
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                                  env=swarm_env({"OPENBLAS_NUM_THREADS": "1"}))  # fmt: skip
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"ran past {timeout_s:g} s: {shlex.join(cmd)}") from None
        if done.returncode != 0:
            tail = done.stderr.strip()[-800:]
            raise RuntimeError(f"exit {done.returncode}: {shlex.join(cmd)}\n{tail}")
        folders.append((p, out))
    (_, first), rest = folders[0], folders[1:]
    return [f"processes {p}: {line}" for p, out in rest for line in run_diff(first, out)]


def _span(value: Any) -> Any:
    """An argparse type for ``LO-HI`` (or one value, ``N``) as a ``(low, high)`` pair, each end
    read by ``value`` (one of :mod:`swarm.cli.argtypes`' checked numbers)."""

    def parse(text: str) -> tuple[Any, Any]:
        lo, _, hi = text.partition("-")
        pair = (value(lo), value(hi or lo))
        if pair[0] > pair[1]:
            raise argparse.ArgumentTypeError(f"expected LO <= HI (got {text!r})")
        return pair

    return parse


def _placements(text: str) -> list[int]:
    """``0,1,2`` -> [0, 1, 2], in the order given (the first is the reference)."""
    return [int(NONNEG_INT(p)) for p in text.split(",")]


def _campaign(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m swarm.testing.fuzz",
        description="Random missions, each run in several placements and compared "
        "(swarm.testing.fuzz). Exit status 1 when a mission differed or failed.",
    )
    parser.add_argument("--minutes", type=NONNEG_FLOAT, default=10.0, help="how long (10)")
    parser.add_argument("--start", type=NONNEG_INT, default=0, help="the first mission seed")
    parser.add_argument("--processes", type=_placements, default=[0, 1, 2],
                        help="placements, the reference first (default 0,1,2)")  # fmt: skip
    parser.add_argument("--policy", action="append", help="a policy to draw from; repeatable")
    parser.add_argument("--scenario", action="append", help="a scenario to draw from; repeatable")
    parser.add_argument("--robots", type=_span(POSITIVE_INT), default=(2, 8), metavar="LO-HI",
                        help="swarm sizes (default 2-8)")  # fmt: skip
    parser.add_argument("--t-max", type=_span(POSITIVE_FLOAT), default=(30.0, 150.0),
                        metavar="LO-HI", help="time limits, s (default 30-150)")  # fmt: skip
    parser.add_argument("--out", type=Path, required=True, help="a folder for the findings")
    args = parser.parse_args(argv)
    placements = args.processes
    choice: dict[str, Any] = {"robots": args.robots, "t_max": args.t_max}
    if args.policy:
        choice["policies"] = args.policy
    if args.scenario:
        choice["scenarios"] = args.scenario
    deadline = time.monotonic() + 60.0 * args.minutes
    seed, checked, found = args.start, 0, 0
    args.out.mkdir(parents=True, exist_ok=True)
    while time.monotonic() < deadline:
        mission = random_mission(seed, **choice)
        folder = args.out / f"mission-{seed}"
        try:
            lines = placement_diff(mission, placements, root=folder)
        except RuntimeError as exc:
            lines = [f"failed: {exc}"]
        checked += 1
        if lines:
            found += 1
            record = {"seed": seed, "command": str(mission), "processes": placements,
                      "differences": lines}  # fmt: skip
            (folder / "finding.json").write_text(json.dumps(record, indent=1) + "\n")
            print(f"DIFFERS  {mission}\n  " + "\n  ".join(lines[:6]), flush=True)
        else:
            shutil.rmtree(folder, ignore_errors=True)
            print(f"same     {mission}", flush=True)
        seed += 1
    print(f"{checked} missions, {found} differed or failed (seeds {args.start}..{seed - 1})")
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(_campaign())
