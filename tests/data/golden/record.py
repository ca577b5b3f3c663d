"""Record the golden missions that tests/test_golden.py replays.

Cases 1-4 at the alphas that were their defaults when they were first recorded (0.4 for cases
1-3, 0.1 for case 4; since issue 12 the default is the adaptive ``auto``, so the alpha is given
explicitly), 5 robots, seeds 0-2, run through the ``swarm`` CLI both in one process and with
``--processes 2``; the two placements must agree, and one copy of each mission's comparable
result, leg trace and message log is kept here. Run from the repository root with the package
installed, optionally naming the cases to record again::

    python tests/data/golden/record.py [case3 ...]

Recorded on 2026-12-16 from commit 9dde921 (before the structure refactor of issue 9), so that
the refactor can be shown not to change a single seeded result. Re-recorded for issues 11 and 12
(after merging both): hyperparameters fitted on a subset, incremental thinning and the Newton x̄*
search change outcomes (measured over seeds in ``docs/performance.md``), and case 3's field was
rebuilt (its decoys now lie beside the way to the source). Re-recorded on 2026-12-21 when the
acquisition's σ came from the kernel's expansion on the reachable disc (the same values to float64
rounding): of all twelve missions only ``knowledge_gain_mean`` moved, in its 12th digit (the mean
of g); every leg, message and other result field stayed bit for bit. From then on the missions
run on a pinned numeric platform (below).

A seeded mission repeats bit for bit on one numeric platform, not across all of them: numpy
dispatches its float64 kernels (exp, sums, products) by the CPU's SIMD level, and OpenBLAS its
BLAS and LAPACK kernels, and the AVX-512 kernels round differently in the last bit from the AVX2
ones (a new machine of this workplace, an AVX-512 EPYC, failed every recording made on an AVX2
one). ``PLATFORM_ENV`` pins both to the x86-64-v3 (AVX2 + FMA) level, so the recordings hold on
any x86-64 machine that has it; the replay skips elsewhere (``platform_supported``).
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
CASES = ("case1", "case2", "case3", "case4")
SEEDS = (0, 1, 2)
ALPHAS = {"case1": "0.4", "case2": "0.4", "case3": "0.4", "case4": "0.1"}
"""The alpha each case is replayed at: its default before the adaptive alpha (issue 12)."""
# Fields that legitimately differ between runs or placements.
VOLATILE = {
    "wall_time_s",
    "startup_s",
    "decision_ms_p50",
    "decision_ms_p95",
    "events_per_s",
    "processes",
    "version",
    # added since the first recording; they name the run and where it ran
    "run_id",
    "endpoints",
    "placement",
    "provenance",  # the command line and the checkout it ran from
}


PLATFORM_ENV = {
    # numpy: no dispatch above x86-64-v3 (its AVX-512 groups); names it does not know are ignored
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR",
    # OpenBLAS (numpy's and scipy's copies): the Haswell kernels, AVX2 + FMA
    "OPENBLAS_CORETYPE": "Haswell",
}
"""The environment every recorded and replayed mission runs in (set before numpy loads)."""


def platform_supported() -> tuple[bool, str]:
    """Whether this machine can run at ``PLATFORM_ENV``'s level, and why not."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False, f"the recordings are of x86-64 arithmetic (this is {platform.machine()})"
    import numpy as np

    features = np._core._multiarray_umath.__cpu_features__
    if not (features.get("AVX2") and features.get("FMA3")):
        return False, "the recordings need AVX2 and FMA (x86-64-v3)"
    return True, ""


def run(case: str, seed: int, processes: int, out: Path) -> dict:
    """One mission through the CLI, in a process of its own at ``PLATFORM_ENV``."""
    cmd = [sys.executable, "-m", "swarm.cli", "run", case, "--seed", str(seed), "--quiet"]
    cmd += ["--alpha", ALPHAS[case]]
    cmd += ["--processes", str(processes), "--out", str(out), "--json"]
    env = {**os.environ, **PLATFORM_ENV}
    done = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    return json.loads(done.stdout)


def comparable(result: dict) -> dict:
    return {k: v for k, v in result.items() if k not in VOLATILE}


def main(cases: list[str]) -> None:
    ok, why = platform_supported()
    if not ok:
        raise SystemExit(f"cannot record here: {why}")
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        raise SystemExit(f"unknown case {unknown[0]!r} (expected some of {', '.join(CASES)})")
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases or CASES:
            for seed in SEEDS:
                name = f"{case}-seed{seed}"
                runs = {}
                for processes in (0, 2):
                    out = Path(tmp) / f"{name}-p{processes}"
                    runs[processes] = (run(case, seed, processes, out), out)
                (r0, d0), (r2, d2) = runs[0], runs[2]
                assert comparable(r0) == comparable(r2), f"{name}: placements disagree"
                for f in ("legs.csv", "messages.csv"):
                    assert (d0 / f).read_bytes() == (d2 / f).read_bytes(), f"{name}: {f}"
                dest = HERE / name
                dest.mkdir(exist_ok=True)
                (dest / "result.json").write_text(
                    json.dumps(comparable(r0), indent=1, sort_keys=True) + "\n"
                )
                for f in ("legs.csv", "messages.csv"):
                    shutil.copyfile(d0 / f, dest / f)
                print(name, "ok", r0["reason"], r0["completion_time_s"], file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv[1:])
