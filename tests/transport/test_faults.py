"""transport.faults: parsing, the fault statistics, the deterministic order of checks.

Statistical tests run a fixed seed, so each is a deterministic check; the acceptance band is the
99.9% two-sided normal interval (z = 3.29) of the statistic, so a correct implementation passes
for all but ~1 in 1000 seeds and a wrong rate or moment is caught with a wide margin.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from transport.errors import ConfigError
from transport.faults import (
    CAUSES,
    GE_BLOCK,
    FaultConfig,
    FaultInjector,
    Verdict,
    parse_fault_args,
)

Z = 3.29  # 99.9% two-sided
SEED = 20190818


def verdicts(inj: FaultInjector, n: int, sender: int = 1, t: float = 1.0, **kw) -> list[Verdict]:
    return [inj.judge(sender, k, t, **kw) for k in range(n)]


# --- parsing ------------------------------------------------------------------------------------


def test_parse_every_key():
    table = parse_fault_args(
        [
            "latency=0.2",
            "jitter=0.05",
            "jitter_dist=normal",
            "loss=0.1",
            "burst=0.01,0.3",
            "range=5.0",
            "partition=0-2|3,4@100:200",
            "partition=5@0:inf",
            "blackout=3@100:200",
            "blackout=1-2@5:6",
            "crash=2@150",
        ]
    )
    assert table == {
        "latency_s": 0.2,
        "jitter_s": 0.05,
        "jitter_dist": "normal",
        "loss": 0.1,
        "ge_p_good_to_bad": 0.01,
        "ge_p_bad_to_good": 0.3,
        "range_m": 5.0,
        "partitions": [
            {"groups": [[0, 1, 2], [3, 4]], "t_start": 100.0, "t_end": 200.0},
            {"groups": [[5]], "t_start": 0.0, "t_end": math.inf},
        ],
        "blackouts": [
            {"robot": 3, "t_start": 100.0, "t_end": 200.0},
            {"robot": 1, "t_start": 5.0, "t_end": 6.0},
            {"robot": 2, "t_start": 5.0, "t_end": 6.0},
        ],
        "crashes": [{"robot": 2, "t": 150.0}],
    }
    cfg = FaultConfig.from_args(["burst=0.1,0.2,0.01,0.9", "range=none"])
    assert (cfg.ge_p_good_to_bad, cfg.ge_p_bad_to_good, cfg.ge_loss_good, cfg.ge_loss_bad) == (
        0.1, 0.2, 0.01, 0.9,
    )  # fmt: skip
    assert cfg.range_m is None


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("loss=1.5", r"fault 'loss' must be a probability in \[0, 1\] \(got '1.5'\)"),
        ("loss=abc", r"fault 'loss' must be a probability in \[0, 1\] \(got 'abc'\)"),
        ("loss", r"fault must be KEY=VALUE \(got 'loss'\)"),
        ("drop=0.1", r"unknown fault 'drop' \(expected one of latency, jitter"),
        ("latency=-1", r"fault 'latency' must be a finite number of seconds >= 0 \(got '-1'\)"),
        ("jitter=nan", r"fault 'jitter' must be a finite number"),
        ("jitter_dist=cauchy", r"fault 'jitter_dist' must be one of uniform, normal, exponential"),
        ("burst=0.1", r"fault 'burst' must be P_GB,P_BG\[,LOSS_GOOD,LOSS_BAD\]"),
        ("burst=0.1,0.2,0.3", r"fault 'burst' must be P_GB,P_BG"),
        ("burst=0.1,2", r"fault 'burst' must be .* \(got '2'\)"),
        ("range=0", r"fault 'range' must be a distance in metres > 0 \(or none\) \(got '0'\)"),
        ("range=far", r"fault 'range' must be a distance"),
        ("partition=0-2|3-4", r"fault 'partition' must be GROUP\|GROUP...@T_START:T_END"),
        ("partition=0-2|x@1:2", r"fault 'partition' must be robot ids like 0-2,5"),
        ("partition=2-0@1:2", r"fault 'partition' must be robot ids"),
        ("partition=0-2|2-4@1:2", r"fault 'partitions.0': partition groups must be disjoint"),
        ("partition=0|1@5:5", r"fault 'partition' must be ROBOTS@T_START:T_END with 0 <= T_START"),
        ("blackout=3", r"fault 'blackout' must be ROBOTS@T_START:T_END like 3@100:200"),
        ("blackout=3@200:100", r"fault 'blackout' must be .* \(got '3@200:100'\)"),
        ("blackout=3@inf:inf", r"fault 'blackout' must be"),
        ("crash=2", r"fault 'crash' must be ROBOTS@T like 2@150 \(got '2'\)"),
        ("crash=2@inf", r"fault 'crash' must be ROBOTS@T"),
        ("crash=-1@3", r"fault 'crash' must be"),
    ],
)
def test_parse_errors_name_key_expectation_and_input(item, match):
    with pytest.raises(ConfigError, match=match):
        FaultConfig.from_args([item])


def test_table_errors():
    with pytest.raises(ConfigError, match=r"fault 'loss': .*less than or equal to 1 \(got 2\)"):
        FaultConfig.from_args([], {"loss": 2})
    with pytest.raises(ConfigError, match=r"unknown fault 'lost' in \[faults\] \(expected one of"):
        FaultConfig.from_args([], {"lost": 0.1})
    with pytest.raises(ConfigError, match=r"fault 'blackouts.0.t_end': .*greater than or equal"):
        FaultConfig.from_args([], {"blackouts": [{"robot": 1, "t_start": 0, "t_end": -1}]})
    with pytest.raises(ConfigError, match=r"\[faults\] must be a table \(got list\)"):
        FaultConfig.from_args([], [1, 2])  # type: ignore[arg-type]
    assert issubclass(ConfigError, ValueError)


def test_flags_replace_table_keys():
    table = {
        "loss": 0.1,
        "latency_s": 0.5,
        "crashes": [{"robot": 1, "t": 10.0}],
        "blackouts": [{"robot": 0, "t_start": 1, "t_end": 2}],
    }
    cfg = FaultConfig.from_args(["loss=0.3", "crash=4@20", "crash=5@30", "loss=0.2"], base=table)
    assert cfg.loss == 0.2  # flags over the table; the last repeated scalar flag wins
    assert cfg.latency_s == 0.5  # untouched table keys stay
    assert [(c.robot, c.t) for c in cfg.crashes] == [(4, 20.0), (5, 30.0)]  # list replaced
    assert len(cfg.blackouts) == 1
    assert FaultConfig.from_args(["jitter=0.1"], base=cfg).loss == 0.2  # a config as base
    assert FaultConfig.from_args([], table) == FaultConfig.model_validate(table)


def test_config_helpers():
    assert FaultConfig().is_noop and not FaultConfig().burst_enabled
    assert not FaultConfig(loss=0.1).is_noop
    assert FaultConfig(ge_p_good_to_bad=0.1).burst_enabled
    cfg = FaultConfig.from_args(["crash=2@150", "crash=2@100", "crash=1@5"])
    assert cfg.crash_times() == {2: 100.0, 1: 5.0}
    assert cfg.is_noop  # crashes are the runner's business, not the radio's


# --- the injector: rules ------------------------------------------------------------------------


def test_no_faults_delivers_everything_at_send_time():
    inj = FaultInjector(FaultConfig(), SEED, receiver=0)
    assert verdicts(inj, 5) == [Verdict(True, 1.0, None)] * 5
    assert inj.delivered == 5 and inj.dropped == 0 and inj.counts == dict.fromkeys(CAUSES, 0)


def test_range_cut_is_exact_at_the_boundary():
    R = 5.0
    inj = FaultInjector(FaultConfig(range_m=R), SEED, receiver=0)
    assert inj.judge(1, 0, 0.0, (0.0, 0.0), (R, 0.0)).delivered  # dist == R delivers
    assert inj.judge(1, 1, 0.0, (0.0, 0.0), (3.0, 4.0)).delivered  # hypot(3, 4) == 5 exactly
    assert inj.judge(1, 2, 0.0, np.array([1.0, 1.0]), np.array([1.0, 1.0 + R])).delivered
    v = inj.judge(1, 3, 0.0, (0.0, 0.0), (R + 1e-9, 0.0))
    assert v == Verdict(False, 0.0, "range")
    assert inj.counts["range"] == 1 and inj.delivered == 3
    with pytest.raises(ValueError, match="needs sender_pos and receiver_pos"):
        inj.judge(1, 4, 0.0)


def test_partitions_by_time_window():
    cfg = FaultConfig.from_args(["partition=0-2|3-4@100:200"])
    to3 = FaultInjector(cfg, SEED, receiver=3)
    to1 = FaultInjector(cfg, SEED, receiver=1)
    assert to3.judge(0, 0, 150.0).cause == "partition"
    assert to3.judge(4, 0, 150.0).delivered  # same group
    assert to1.judge(0, 0, 150.0).delivered
    assert to3.judge(0, 1, 99.999).delivered  # before the window
    assert to3.judge(0, 2, 100.0).cause == "partition"  # window is [t_start, t_end)
    assert to3.judge(0, 3, 200.0).delivered
    # robots named in no group form one implicit group together
    solo = FaultConfig.from_args(["partition=0-1@0:10"])
    to2 = FaultInjector(solo, SEED, receiver=2)
    assert to2.judge(0, 0, 5.0).cause == "partition"
    assert to2.judge(3, 0, 5.0).delivered


def test_blackouts_block_sending_and_receiving():
    cfg = FaultConfig.from_args(["blackout=3@10:20"])
    to3, to0 = FaultInjector(cfg, SEED, receiver=3), FaultInjector(cfg, SEED, receiver=0)
    assert to0.judge(3, 0, 15.0).cause == "blackout"  # 3 cannot send
    assert to3.judge(0, 0, 15.0).cause == "blackout"  # 3 cannot receive
    assert to0.judge(1, 0, 15.0).delivered
    assert to0.judge(3, 1, 9.99).delivered and to0.judge(3, 2, 20.0).delivered
    assert to0.sender_blocked(3, 10.0) and to0.sender_blocked(3, 19.99)
    assert not to0.sender_blocked(3, 20.0) and not to0.sender_blocked(1, 15.0)


def test_causes_are_checked_in_the_documented_order():
    everything = FaultConfig.from_args(
        ["blackout=1@0:10", "partition=1|0@0:20", "range=1", "burst=1,0,1,1", "loss=1"]
    )
    inj = FaultInjector(everything, SEED, receiver=0)
    far, near = ((0.0, 0.0), (5.0, 0.0)), ((0.0, 0.0), (0.5, 0.0))
    assert inj.judge(1, 0, 5.0, *far).cause == "blackout"
    assert inj.judge(1, 1, 15.0, *far).cause == "partition"
    assert inj.judge(1, 2, 25.0, *far).cause == "range"
    assert inj.judge(1, 3, 25.0, *near).cause == "burst"
    only_loss = FaultInjector(FaultConfig(loss=1.0, range_m=1.0), SEED, 0)
    assert only_loss.judge(1, 0, 0.0, *near).cause == "loss"
    assert inj.counts == {"blackout": 1, "partition": 1, "range": 1, "burst": 1, "loss": 0}


# --- the injector: statistics -------------------------------------------------------------------


def test_bernoulli_loss_rate():
    n, p = 20_000, 0.1
    inj = FaultInjector(FaultConfig(loss=p), SEED, receiver=0)
    drops = sum(not v.delivered for v in verdicts(inj, n))
    assert abs(drops - n * p) <= Z * math.sqrt(n * p * (1 - p))
    assert inj.counts["loss"] == drops and inj.delivered == n - drops


def test_gilbert_elliott_burst_length_and_stationary_loss():
    """Loss only in the bad state: bursts are the bad sojourns, geometric with mean 1 / p_BG.

    Stationary loss pi_B = p_GB / (p_GB + p_BG). The chain is autocorrelated: the variance of the
    mean of n states is pi_B (1 - pi_B) (1 + lam) / ((1 - lam) n), lam = 1 - p_GB - p_BG.
    Burst lengths have variance (1 - p_BG) / p_BG^2.
    """
    n, p_gb, p_bg = 60_000, 0.05, 0.25
    cfg = FaultConfig(ge_p_good_to_bad=p_gb, ge_p_bad_to_good=p_bg, ge_loss_good=0, ge_loss_bad=1)
    inj = FaultInjector(cfg, SEED, receiver=0)
    lost = np.array([not v.delivered for v in verdicts(inj, n)])
    pi_b, lam = p_gb / (p_gb + p_bg), 1 - p_gb - p_bg
    se_rate = math.sqrt(pi_b * (1 - pi_b) * (1 + lam) / ((1 - lam) * n))
    assert abs(lost.mean() - pi_b) <= Z * se_rate
    edges = np.diff(np.concatenate(([0], lost.astype(int), [0])))
    lengths = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    se_len = math.sqrt((1 - p_bg) / p_bg**2 / len(lengths))
    assert abs(lengths.mean() - 1 / p_bg) <= Z * se_len
    assert inj.counts["burst"] == lost.sum()


def test_gilbert_elliott_state_is_a_pure_function_of_seq():
    cfg = FaultConfig(ge_p_good_to_bad=0.1, ge_p_bad_to_good=0.3, ge_loss_bad=0.8)
    ref = [v.delivered for v in verdicts(FaultInjector(cfg, SEED, 2), 3000)]
    rng = np.random.default_rng(0)
    seqs = rng.permutation(3000)[:500]  # out of order, with gaps
    inj = FaultInjector(cfg, SEED, 2)
    assert [inj.judge(1, int(k), 1.0).delivered for k in seqs] == [ref[k] for k in seqs]
    # crossing a block and jumping far ahead stays cheap and defined
    start = time.perf_counter()
    far = [inj.judge(1, k, 1.0).delivered for k in (GE_BLOCK - 1, GE_BLOCK, 2**62, 5)]
    assert time.perf_counter() - start < 5.0
    assert far[-1] == ref[5]


@pytest.mark.parametrize("dist", ["uniform", "normal", "exponential"])
def test_latency_moments(dist):
    """Mean latency_s, std jitter_s for every distribution (no clipping: latency >= 2 jitter).

    Variance band: Var(s^2) ~ (mu4 - sigma^4) / n, mu4 = 9/5, 3, 9 sigma^4 (uniform, normal,
    exponential).
    """
    n, mean, sd = 20_000, 1.0, 0.1
    cfg = FaultConfig(latency_s=mean, jitter_s=sd, jitter_dist=dist)
    inj = FaultInjector(cfg, SEED, receiver=0)
    lat = np.array([v.deliver_t - 3.0 for v in verdicts(inj, n, t=3.0)])
    assert abs(lat.mean() - mean) <= Z * sd / math.sqrt(n)
    kurt = {"uniform": 9 / 5, "normal": 3.0, "exponential": 9.0}[dist]
    assert abs(lat.var(ddof=1) - sd**2) <= Z * math.sqrt((kurt - 1) * sd**4 / n)
    if dist == "uniform":
        assert lat.min() >= mean - math.sqrt(3) * sd and lat.max() <= mean + math.sqrt(3) * sd
    if dist == "exponential":
        assert lat.min() >= mean - sd - 1e-12


def test_latency_is_clipped_at_zero_and_exact_without_jitter():
    inj = FaultInjector(FaultConfig(jitter_s=1.0, jitter_dist="normal"), SEED, 0)
    assert min(v.deliver_t for v in verdicts(inj, 2000, t=7.0)) == 7.0  # about half clip to 0
    fixed = FaultInjector(FaultConfig(latency_s=0.25), SEED, 0)
    assert {v.deliver_t for v in verdicts(fixed, 10, t=2.0)} == {2.25}


# --- determinism --------------------------------------------------------------------------------

NOISY = FaultConfig(
    loss=0.2, ge_p_good_to_bad=0.05, ge_p_bad_to_good=0.3, latency_s=0.1, jitter_s=0.05
)


def test_same_seed_same_verdicts_other_seed_different():
    a = verdicts(FaultInjector(NOISY, SEED, 0), 500)
    b = verdicts(FaultInjector(NOISY, SEED, 0), 500)
    c = verdicts(FaultInjector(NOISY, SEED + 1, 0), 500)
    assert a == b
    assert [v.delivered for v in a] != [v.delivered for v in c]
    assert [v.deliver_t for v in a] != [v.deliver_t for v in c]


def test_verdicts_do_not_depend_on_call_order_or_other_links():
    forward = FaultInjector(NOISY, SEED, 0)
    ref = {(s, k): forward.judge(s, k, 1.0) for s in (1, 2) for k in range(200)}
    backward = FaultInjector(NOISY, SEED, 0)
    got = {(s, k): backward.judge(s, k, 1.0) for k in reversed(range(200)) for s in (2, 1)}
    assert got == ref
    # links are independent: sender 1 and sender 2 do not share a drop pattern
    assert [ref[1, k].delivered for k in range(200)] != [ref[2, k].delivered for k in range(200)]
    # and each receiver has its own draws
    other = FaultInjector(NOISY, SEED, 3)
    assert [other.judge(1, k, 1.0).delivered for k in range(200)] != [
        ref[1, k].delivered for k in range(200)
    ]


# --- many messages at once ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        [],
        ["range=5"],
        ["range=5", "latency=0.2"],
        ["loss=0.3", "latency=0.1", "jitter=0.05"],
        ["burst=0.1,0.3,0.01,0.9", "range=6"],
        ["partition=0-2|3-5@2:6", "blackout=1@1:4", "blackout=0@5:7", "range=4", "loss=0.2"],
        ["jitter=0.1", "jitter_dist=exponential", "latency=0.3", "blackout=3@0:2"],
    ],
)
@pytest.mark.parametrize("receiver", [0, 4])
def test_judge_many_gives_judges_verdicts_and_counts(args, receiver):
    cfg = FaultConfig.from_args(args)
    rng = np.random.default_rng(len(args) * 10 + receiver)
    k = 400
    senders = rng.integers(0, 7, k)
    seqs = rng.integers(0, 40, k)
    t = rng.choice([0.0, 1.0, 1.999, 2.0, 3.5, 4.0, 5.0, 6.5, 8.0], k)
    a = rng.uniform(-4.0, 4.0, (k, 2))
    b = rng.uniform(-4.0, 4.0, (k, 2))
    b[:20] = a[:20] + np.array([3.0, 4.0])  # exactly at the range 5
    one, many = FaultInjector(cfg, SEED, receiver), FaultInjector(cfg, SEED, receiver)
    ref = [
        one.judge(int(s), int(q), float(x), p, r)
        for s, q, x, p, r in zip(senders, seqs, t, a, b, strict=True)
    ]
    cause, deliver_t = many.judge_many(senders, seqs, t, a, b)
    assert cause.tolist() == [0 if v.cause is None else 1 + CAUSES.index(v.cause) for v in ref]
    assert deliver_t.tolist() == [v.deliver_t for v in ref]
    assert (many.counts, many.delivered) == (one.counts, one.delivered)
    if args:
        assert 0 < many.delivered < k or "range=5" in args


def test_judge_many_needs_positions_for_a_range():
    inj = FaultInjector(FaultConfig(range_m=5.0), SEED, receiver=0)
    with pytest.raises(ValueError, match="needs sender_pos and receiver_pos"):
        inj.judge_many(np.array([1]), np.array([0]), np.array([0.0]))
