"""The radio fault model, applied by each receiver to the radio messages it hears.

Zenoh on loopback loses nothing, and the virtual clock relies on that (its gate waits for every
message announced). Faults are therefore a deterministic, seeded filter that each receiver applies
*after* a message has really arrived (``notes/virtual-clock.md``): :meth:`FaultInjector.judge`
says whether the message counts as delivered and at which virtual time.

A message is judged once per (sender, receiver) at its send time ``t_send``, in a fixed order; the
first rule that applies names the cause:

1. ``blackout``  the sender or the receiver is in a radio blackout at ``t_send``;
2. ``partition`` an active partition puts them in different groups;
3. ``range``     ``|sender_pos - receiver_pos| > range_m`` (both positions at ``t_send``);
4. ``burst``     Gilbert-Elliott burst loss (a two-state Markov chain per link);
5. ``loss``      Bernoulli loss with probability ``loss``.

A delivered message arrives at ``t_send + latency``, where latency has mean ``latency_s`` and
standard deviation ``jitter_s`` under the chosen distribution, clipped at 0. Every random number
comes from ``transport.rng.keyed_rng(seed, "fault", purpose, sender, receiver, seq)``, so a verdict
does not depend on the order messages are judged in or on which process judges them.

Time windows (partitions, blackouts) are half-open: active for ``t_start <= t < t_end``.
Crashes are scheduled by the mission runner; this module only parses and validates them.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from transport.errors import ConfigError
from transport.rng import keyed_rng, keyed_uniform

__all__ = [
    "CAUSES",
    "GE_BLOCK",
    "Blackout",
    "Crash",
    "FaultConfig",
    "FaultInjector",
    "Partition",
    "Verdict",
    "parse_fault_args",
]

CAUSES = ("blackout", "partition", "range", "burst", "loss")
"""Drop causes, in the order they are checked."""
GE_BLOCK = 1 << 16
"""The Gilbert-Elliott chain restarts from its stationary law every GE_BLOCK sequence numbers."""

Prob = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
RobotId = Annotated[int, Field(ge=0)]
EndTime = Annotated[float, Field(ge=0.0)]  # may be inf: "until the end of the mission"

_FROZEN = ConfigDict(frozen=True, extra="forbid")


class _Window(BaseModel):
    model_config = _FROZEN

    t_start: NonNeg
    t_end: EndTime

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not self.t_end > self.t_start:
            raise ValueError(f"t_end must be > t_start (got {self.t_start}:{self.t_end})")
        return self

    def active(self, t: float) -> bool:
        """True if ``t_start <= t < t_end``."""
        return self.t_start <= t < self.t_end


class Partition(_Window):
    """Robots in different groups cannot hear each other during the window.

    Robots listed in no group form one implicit extra group together, so ``groups=[[0, 1]]``
    splits robots 0 and 1 from everyone else.
    """

    groups: tuple[tuple[RobotId, ...], ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _disjoint(self) -> Self:
        seen: set[int] = set()
        for group in self.groups:
            if not group:
                raise ValueError("partition groups must not be empty")
            if seen & set(group):
                raise ValueError(
                    f"partition groups must be disjoint (robot {min(seen & set(group))} twice)"
                )
            seen |= set(group)
        return self

    def group_of(self, robot: int) -> int:
        """Index of the robot's group; -1 for the implicit group of unlisted robots."""
        for i, group in enumerate(self.groups):
            if robot in group:
                return i
        return -1


class Blackout(_Window):
    """The robot neither sends nor receives radio messages during the window."""

    robot: RobotId


class Crash(BaseModel):
    """The runner kills the robot at virtual time ``t`` (it stops everything, for good)."""

    model_config = _FROZEN

    robot: RobotId
    t: NonNeg


class FaultConfig(BaseModel):
    """The fault model of a mission (a scenario's ``[faults]`` table, overridden by flags).

    Attributes:
        latency_s: mean one-way latency, seconds.
        jitter_s: standard deviation of the latency, seconds.
        jitter_dist: ``uniform`` (mean +- sqrt(3) jitter), ``normal`` or ``exponential``
            (shifted so its mean is latency_s: minimum latency_s - jitter_s).
        loss: Bernoulli loss probability per message and receiver.
        ge_p_good_to_bad, ge_p_bad_to_good: Gilbert-Elliott transition probabilities per message
            (burst loss is off while ``ge_p_good_to_bad`` and ``ge_loss_good`` are 0).
        ge_loss_good, ge_loss_bad: loss probability in each state.
        range_m: communication range in metres (None: unlimited).
        partitions, blackouts, crashes: scheduled events.
    """

    model_config = _FROZEN

    latency_s: NonNeg = 0.0
    jitter_s: NonNeg = 0.0
    jitter_dist: Literal["uniform", "normal", "exponential"] = "uniform"
    loss: Prob = 0.0
    ge_p_good_to_bad: Prob = 0.0
    ge_p_bad_to_good: Prob = 1.0
    ge_loss_good: Prob = 0.0
    ge_loss_bad: Prob = 1.0
    range_m: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] | None = None
    partitions: tuple[Partition, ...] = ()
    blackouts: tuple[Blackout, ...] = ()
    crashes: tuple[Crash, ...] = ()

    @property
    def burst_enabled(self) -> bool:
        """True if the Gilbert-Elliott model can drop anything."""
        return self.ge_p_good_to_bad > 0.0 or self.ge_loss_good > 0.0

    @property
    def is_noop(self) -> bool:
        """True if no radio message can be dropped or delayed (crashes aside)."""
        return (
            self.latency_s == 0.0
            and self.jitter_s == 0.0
            and self.loss == 0.0
            and not self.burst_enabled
            and self.range_m is None
            and not self.partitions
            and not self.blackouts
        )

    def min_latency_s(self) -> float:
        """The smallest one-way radio latency the model can draw, s (0 if unbounded below)."""
        if self.jitter_s == 0.0:
            return self.latency_s
        if self.jitter_dist == "uniform":
            return max(0.0, self.latency_s - math.sqrt(3.0) * self.jitter_s)
        if self.jitter_dist == "exponential":
            return max(0.0, self.latency_s - self.jitter_s)
        return 0.0  # normal: clipped at 0

    def lookahead(self) -> dict[str, float]:
        """Per counted stream, the delay every frame is guaranteed to take (radio: the minimum
        latency): the virtual clock may run participants this far apart at once."""
        lat = self.min_latency_s()
        return {"radio": lat} if lat > 0 else {}

    def crash_times(self) -> dict[int, float]:
        """Earliest scheduled crash time per robot."""
        out: dict[int, float] = {}
        for c in self.crashes:
            out[c.robot] = min(c.t, out.get(c.robot, math.inf))
        return out

    @classmethod
    def from_args(
        cls, items: Iterable[str] = (), base: Mapping[str, Any] | FaultConfig | None = None
    ) -> FaultConfig:
        """Build a config from ``--fault KEY=VALUE`` strings over a base table.

        Precedence: a key given by a flag replaces the same key of ``base`` (for the list keys
        ``partitions``, ``blackouts``, ``crashes`` too: the flags' list replaces the table's);
        repeated list flags accumulate; a repeated scalar flag keeps the last value.

        Args:
            items: flag values such as ``"loss=0.1"`` (see :func:`parse_fault_args`).
            base: the scenario's ``[faults]`` table (field names as keys), or a FaultConfig.

        Raises:
            ConfigError: a flag or a table entry is invalid; the message names the key.
        """
        merged: dict[str, Any] = {}
        if isinstance(base, FaultConfig):
            merged.update(base.model_dump())
        elif base is not None:
            if not isinstance(base, Mapping):
                raise ConfigError(f"[faults] must be a table (got {type(base).__name__})")
            merged.update(base)
        merged.update(parse_fault_args(items))
        try:
            return cls.model_validate(merged)
        except ValidationError as exc:
            err = exc.errors(include_url=False)[0]
            loc = ".".join(str(p) for p in err["loc"]) or "faults"
            if err["type"] == "extra_forbidden":
                known = ", ".join(cls.model_fields)
                raise ConfigError(
                    f"unknown fault {loc!r} in [faults] (expected one of {known})"
                ) from None
            msg = err["msg"].removeprefix("Value error, ")
            raise ConfigError(f"fault '{loc}': {msg} (got {err['input']!r})") from None


# --- --fault KEY=VALUE parsing ------------------------------------------------------------------

_ALIASES = {"latency": "latency_s", "jitter": "jitter_s", "range": "range_m"}
_KEYS = (
    "latency", "jitter", "jitter_dist", "loss", "burst", "range", "partition", "blackout", "crash",
)  # fmt: skip
_NUM = r"[0-9.eE+\-]+|inf"


def _bad(key: str, expected: str, got: str) -> ConfigError:
    return ConfigError(f"fault '{key}' must be {expected} (got {got!r})")


def _float(key: str, text: str, expected: str, lo: float = 0.0, hi: float = math.inf) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _bad(key, expected, text) from None
    if not (lo <= value <= hi) or math.isnan(value):
        raise _bad(key, expected, text)
    return value


def _ids(key: str, text: str, whole: str) -> list[int]:
    """``"0-2,5"`` -> [0, 1, 2, 5]."""
    out: list[int] = []
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m or (m[2] is not None and int(m[2]) < int(m[1])):
            raise _bad(key, "robot ids like 0-2,5", whole)
        out.extend(range(int(m[1]), int(m[2] or m[1]) + 1))
    return out


def _window(key: str, text: str, whole: str) -> tuple[float, float]:
    m = re.fullmatch(rf"\s*({_NUM})\s*:\s*({_NUM})\s*", text)
    expected = "ROBOTS@T_START:T_END with 0 <= T_START < T_END"
    if not m:
        raise _bad(key, expected, whole)
    t0, t1 = _float(key, m[1], expected), _float(key, m[2], expected)
    if not (math.isfinite(t0) and t1 > t0):
        raise _bad(key, expected, whole)
    return t0, t1


def parse_fault_args(items: Iterable[str]) -> dict[str, Any]:
    """Parse ``--fault KEY=VALUE`` strings into a ``[faults]`` table.

    Keys: ``latency=S``, ``jitter=S``, ``jitter_dist=uniform|normal|exponential``, ``loss=P``,
    ``burst=P_GB,P_BG[,LOSS_GOOD,LOSS_BAD]``, ``range=M`` (or ``none``),
    ``partition=0-2|3-4@T0:T1`` (groups of ids separated by ``|``), ``blackout=3@T0:T1`` (ids may
    be a list), ``crash=2@T``. Times may be ``inf`` as an end.

    Args:
        items: the flag values, in command-line order.

    Returns:
        A dict keyed by :class:`FaultConfig` field names, ready for ``FaultConfig.from_args``.

    Raises:
        ConfigError: unknown key, missing ``=``, or a bad value; the message names the key,
            what was expected and what came.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep:
            raise ConfigError(f"fault must be KEY=VALUE (got {item!r})")
        if key not in _KEYS:
            raise ConfigError(f"unknown fault {key!r} (expected one of {', '.join(_KEYS)})")
        if key in ("latency", "jitter"):
            out[_ALIASES[key]] = _float(key, value, "a finite number of seconds >= 0", hi=1e300)
        elif key == "jitter_dist":
            if value not in ("uniform", "normal", "exponential"):
                raise _bad(key, "one of uniform, normal, exponential", value)
            out[key] = value
        elif key == "loss":
            out[key] = _float(key, value, "a probability in [0, 1]", hi=1.0)
        elif key == "burst":
            parts = value.split(",")
            expected = "P_GB,P_BG[,LOSS_GOOD,LOSS_BAD], probabilities in [0, 1]"
            if len(parts) not in (2, 4):
                raise _bad(key, expected, value)
            probs = [_float(key, p.strip(), expected, hi=1.0) for p in parts]
            names = ("ge_p_good_to_bad", "ge_p_bad_to_good", "ge_loss_good", "ge_loss_bad")
            out.update(zip(names, probs, strict=False))
        elif key == "range":
            if value.lower() in ("none", "off", "inf"):
                out["range_m"] = None
            else:
                out["range_m"] = _float(key, value, "a distance in metres > 0 (or none)", hi=1e300)
                if out["range_m"] == 0.0:
                    raise _bad(key, "a distance in metres > 0 (or none)", value)
        elif key == "partition":
            groups, at, window = value.partition("@")
            if not at:
                raise _bad(key, "GROUP|GROUP...@T_START:T_END like 0-2|3-4@100:200", value)
            t0, t1 = _window(key, window, value)
            ids = [_ids(key, g, value) for g in groups.split("|")]
            out.setdefault("partitions", []).append({"groups": ids, "t_start": t0, "t_end": t1})
        elif key == "blackout":
            robots, at, window = value.partition("@")
            if not at:
                raise _bad(key, "ROBOTS@T_START:T_END like 3@100:200", value)
            t0, t1 = _window(key, window, value)
            for r in _ids(key, robots, value):
                out.setdefault("blackouts", []).append({"robot": r, "t_start": t0, "t_end": t1})
        else:  # crash
            m = re.fullmatch(rf"\s*([\d,\-\s]+)@\s*({_NUM})\s*", value)
            if not m or not math.isfinite(t := _float(key, m[2], "ROBOTS@T like 2@150")):
                raise _bad(key, "ROBOTS@T like 2@150", value)
            for r in _ids(key, m[1], value):
                out.setdefault("crashes", []).append({"robot": r, "t": t})
    return out


# --- the injector -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Verdict:
    """What the fault model decided for one message at one receiver.

    Attributes:
        delivered: whether the receiver gets the message.
        deliver_t: virtual delivery time (``t_send`` when dropped).
        cause: None if delivered, else one of CAUSES.
    """

    delivered: bool
    deliver_t: float
    cause: str | None = None


class _Chain:
    """Cached Gilbert-Elliott states of one link, for the current block of sequence numbers."""

    __slots__ = ("block", "rng", "states")

    def __init__(self) -> None:
        self.block = -1
        self.rng: np.random.Generator | None = None
        self.states = bytearray()


class FaultInjector:
    """Judge the radio messages one receiver hears (sync core; no asyncio, no I/O).

    Args:
        config: the fault model.
        seed: the mission seed.
        receiver: the robot id of the receiver.

    Attributes:
        counts: drops so far by cause (every key of CAUSES present).
        delivered: messages delivered so far.
    """

    def __init__(self, config: FaultConfig, seed: int, receiver: int) -> None:
        self.config = config
        self.seed = int(seed)
        self.receiver = int(receiver)
        self.counts: dict[str, int] = dict.fromkeys(CAUSES, 0)
        self.delivered = 0
        self._blackouts: dict[int, list[Blackout]] = {}
        for b in config.blackouts:
            self._blackouts.setdefault(b.robot, []).append(b)
        self._chains: dict[int, _Chain] = {}
        p_gb, p_bg = config.ge_p_good_to_bad, config.ge_p_bad_to_good
        # Stationary probability of the bad state: pi_B = p_GB / (p_GB + p_BG).
        self._pi_bad = p_gb / (p_gb + p_bg) if p_gb + p_bg > 0 else 0.0

    @property
    def dropped(self) -> int:
        """Messages dropped so far, all causes."""
        return sum(self.counts.values())

    def sender_blocked(self, robot: int, t: float) -> bool:
        """True if ``robot`` is in a radio blackout at ``t`` (it must not send then)."""
        if not self._blackouts:
            return False
        return any(b.active(t) for b in self._blackouts.get(robot, ()))

    def judge(
        self,
        sender: int,
        seq: int,
        t_send: float,
        sender_pos: tuple[float, float] | np.ndarray | None = None,
        receiver_pos: tuple[float, float] | np.ndarray | None = None,
    ) -> Verdict:
        """Decide whether this receiver gets message ``(sender, seq)`` sent at ``t_send``.

        Deterministic: the verdict depends only on the config, the seed, the arguments and the
        receiver id, never on the order of calls. Updates ``counts`` / ``delivered``.

        Args:
            sender: the sending robot.
            seq: the sender's sequence number of the message.
            t_send: its virtual send time.
            sender_pos, receiver_pos: positions at ``t_send``; required when ``range_m`` is set.

        Returns:
            The :class:`Verdict`.

        Raises:
            ValueError: ``range_m`` is set and a position is missing.
        """
        cause = self._drop_cause(sender, seq, t_send, sender_pos, receiver_pos)
        if cause is not None:
            self.counts[cause] += 1
            return Verdict(False, t_send, cause)
        self.delivered += 1
        return Verdict(True, t_send + self._latency(sender, seq), None)

    def judge_many(
        self,
        senders: np.ndarray,
        seqs: np.ndarray,
        t_send: np.ndarray,
        sender_pos: np.ndarray | None = None,
        receiver_pos: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`judge` for ``k`` messages at once, in order: the same verdicts and counts.

        Blackouts, partitions and the range are decided with array operations; the burst chain,
        loss and latency jitter draw one keyed number per message, as :meth:`judge` does (only
        for the messages still undecided, in the order given).

        Args:
            senders, seqs, t_send: shape (k,).
            sender_pos, receiver_pos: shape (k, 2); required when ``range_m`` is set.

        Returns:
            ``(cause, deliver_t)``: cause codes, shape (k,) int (0: delivered, else 1 + the
            index in CAUSES), and delivery times (``t_send`` when dropped).
        """
        cfg = self.config
        senders = np.asarray(senders, dtype=np.int64)
        seqs = np.asarray(seqs, dtype=np.int64)
        t = np.asarray(t_send, dtype=np.float64)
        k = len(t)
        cause = np.zeros(k, dtype=np.int64)
        open_ = np.ones(k, dtype=bool)  # not dropped yet

        def drop(mask: np.ndarray, name: str) -> None:
            mask &= open_
            cause[mask] = 1 + CAUSES.index(name)
            open_[mask] = False

        if self._blackouts:
            mask = np.zeros(k, dtype=bool)
            for robot, windows in self._blackouts.items():
                for b in windows:
                    on = (b.t_start <= t) & (t < b.t_end)
                    mask |= on & (senders == robot) if robot != self.receiver else on
            drop(mask, "blackout")
        if cfg.partitions:
            mask = np.zeros(k, dtype=bool)
            for part in cfg.partitions:
                group = np.full(k, -1, dtype=np.int64)
                for i, members in enumerate(part.groups):
                    group[np.isin(senders, members)] = i
                on = (part.t_start <= t) & (t < part.t_end)
                mask |= on & (group != part.group_of(self.receiver))
            drop(mask, "partition")
        if cfg.range_m is not None:
            if sender_pos is None or receiver_pos is None:
                raise ValueError("judge_many needs sender_pos and receiver_pos when range_m is set")
            a = np.asarray(sender_pos, dtype=np.float64).reshape(k, 2)
            b = np.asarray(receiver_pos, dtype=np.float64).reshape(k, 2)
            dist = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
            far = dist > cfg.range_m
            # numpy's hypot and math.hypot may differ in the last bit: near the range, decide
            # as judge does.
            for i in np.flatnonzero(np.abs(dist - cfg.range_m) <= 1e-9 * cfg.range_m).tolist():
                far[i] = math.hypot(a[i, 0] - b[i, 0], a[i, 1] - b[i, 1]) > cfg.range_m
            drop(far, "range")
        if cfg.burst_enabled or cfg.loss > 0.0:
            for i in np.flatnonzero(open_).tolist():
                snd, sq = int(senders[i]), int(seqs[i])
                if cfg.burst_enabled:
                    p = cfg.ge_loss_bad if self._ge_bad(snd, sq) else cfg.ge_loss_good
                    if p > 0.0 and self._uniform("burst", snd, sq) < p:
                        cause[i], open_[i] = 1 + CAUSES.index("burst"), False
                        continue
                if cfg.loss > 0.0 and self._uniform("loss", snd, sq) < cfg.loss:
                    cause[i], open_[i] = 1 + CAUSES.index("loss"), False
        deliver_t = t.copy()
        if cfg.jitter_s == 0.0:
            deliver_t[open_] = t[open_] + cfg.latency_s
        else:
            for i in np.flatnonzero(open_).tolist():
                deliver_t[i] = t[i] + self._latency(int(senders[i]), int(seqs[i]))
        codes = np.bincount(cause, minlength=len(CAUSES) + 1)
        for j, name in enumerate(CAUSES):
            self.counts[name] += int(codes[j + 1])
        self.delivered += int(codes[0])
        return cause, deliver_t

    def _drop_cause(
        self, sender: int, seq: int, t: float, sender_pos: Any, receiver_pos: Any
    ) -> str | None:
        cfg = self.config
        if self.sender_blocked(sender, t) or self.sender_blocked(self.receiver, t):
            return "blackout"
        for p in cfg.partitions:
            if p.active(t) and p.group_of(sender) != p.group_of(self.receiver):
                return "partition"
        if cfg.range_m is not None:
            if sender_pos is None or receiver_pos is None:
                raise ValueError("judge needs sender_pos and receiver_pos when range_m is set")
            dist = math.hypot(
                float(sender_pos[0]) - float(receiver_pos[0]),
                float(sender_pos[1]) - float(receiver_pos[1]),
            )
            if dist > cfg.range_m:  # exactly at the range still delivers
                return "range"
        if cfg.burst_enabled:
            p = cfg.ge_loss_bad if self._ge_bad(sender, seq) else cfg.ge_loss_good
            if p > 0.0 and self._uniform("burst", sender, seq) < p:
                return "burst"
        if cfg.loss > 0.0 and self._uniform("loss", sender, seq) < cfg.loss:
            return "loss"
        return None

    def _uniform(self, purpose: str, sender: int, seq: int) -> float:
        return keyed_uniform(self.seed, "fault", purpose, sender, self.receiver, seq)

    def _latency(self, sender: int, seq: int) -> float:
        cfg = self.config
        if cfg.jitter_s == 0.0:
            return cfg.latency_s
        rng = keyed_rng(self.seed, "fault", "latency", sender, self.receiver, seq)
        j = cfg.jitter_s
        if cfg.jitter_dist == "uniform":  # U(-a, a) has std a / sqrt(3)
            lat = cfg.latency_s + j * math.sqrt(3.0) * (2.0 * rng.random() - 1.0)
        elif cfg.jitter_dist == "normal":
            lat = cfg.latency_s + j * rng.standard_normal()
        else:  # Exp(scale j) has mean j and std j; shift it so the mean is latency_s
            lat = cfg.latency_s - j + rng.exponential(j)
        return max(0.0, float(lat))

    def _ge_bad(self, sender: int, seq: int) -> bool:
        """Gilbert-Elliott state of link (sender -> receiver) at ``seq``: True = bad.

        The chain is stepped once per sequence number. Within block ``b = seq // GE_BLOCK`` its
        uniforms are the stream ``keyed_rng(seed, "fault", "ge_state", sender, receiver, b)``,
        consumed in order: the first decides the block's start state from the stationary law
        (bad with probability pi_B), the i-th the transition into ``b * GE_BLOCK + i``. So the
        state at ``seq`` is a pure function of (seed, sender, receiver, seq). We cache the states
        of the current block per link and, when ``seq`` jumps, step through the gap. Restarting
        each block bounds that work (a corrupted seq cannot stall the receiver) at the price of
        cutting bursts every 65536 messages of one sender, which no mission comes near.
        """
        block, i = divmod(seq, GE_BLOCK)
        chain = self._chains.get(sender)
        if chain is None:
            chain = self._chains[sender] = _Chain()
        if chain.block != block:
            chain.block = block
            chain.rng = keyed_rng(self.seed, "fault", "ge_state", sender, self.receiver, block)
            chain.states = bytearray()
        states, rng = chain.states, chain.rng
        assert rng is not None
        if i >= len(states):
            p_gb, p_bg = self.config.ge_p_good_to_bad, self.config.ge_p_bad_to_good
            for u in rng.random(i + 1 - len(states)).tolist():
                if not states:
                    states.append(u < self._pi_bad)
                elif states[-1]:
                    states.append(not (u < p_bg))  # bad -> good with p_BG
                else:
                    states.append(u < p_gb)  # good -> bad with p_GB
        return bool(states[i])
