"""The key-expression layout: everything one mission says lives under ``swarm/<run>/``.

Two missions on one machine (or one network) use different run ids and so never hear each
other. Build keys only through these functions so the layout is written down once.

This module is also the observer API's map: the stream names (:data:`RADIO_STREAM`,
:data:`LEG_STREAM`, :data:`END_STREAM`) and :func:`parse_stream_key` to read a key back (the
message each stream carries is :data:`transport.framing.STREAM_MESSAGES`). A program following
a mission subscribes to ``stream_all(run, name)`` and reads each sample with
:func:`transport.framing.read_counted` (or iterates a :class:`transport.observe.MissionObserver`).

```
swarm/<run>/radio/<robot>            Plan broadcasts (faults apply at the receiver)
swarm/<run>/sim/field                queryable: FieldQuery -> FieldReading
swarm/<run>/sim/leg/<robot>          Leg telemetry (ground truth; no faults)
swarm/<run>/sim/end/<sender>         MissionEnd (sender is the simulator, id -1 -> "sim")
swarm/<run>/clock/...                virtual clock protocol
swarm/<run>/ctl/shutdown             the runner tells worker processes to close
swarm/<run>/alive/<participant>      liveliness tokens
swarm/<run>/robot/<robot>/knowledge  queryable: the robot's model on a grid
swarm/<run>/robot/<robot>/report     queryable: the robot's counters and logs (end of mission)
swarm/<run>/replay/<stream>/<sender> queryable: a sender's recent frames (refetched after loss)
```
"""

from __future__ import annotations

import re

__all__ = [
    "COUNTED_STREAMS",
    "END_STREAM",
    "LEG_STREAM",
    "RADIO_STREAM",
    "RUN_ID_PATTERN",
    "SIM_ID",
    "alive",
    "alive_all",
    "clock",
    "control",
    "field",
    "knowledge",
    "parse_participant",
    "parse_stream_key",
    "participant_name",
    "replay",
    "report",
    "root",
    "stream",
    "stream_all",
    "validate_chunk",
    "validate_run_id",
]

RUN_ID_PATTERN = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
SIM_ID = -1  # participant id of the simulator (ordered before robots at equal times)

RADIO_STREAM = "radio"
"""Robots' ``Plan`` broadcasts; the fault model applies at each receiver."""
LEG_STREAM = "sim/leg"
"""Robots' ``Leg`` telemetry to the referee (ground truth of motion; no faults)."""
END_STREAM = "sim/end"
"""The referee's ``MissionEnd``."""
COUNTED_STREAMS = (RADIO_STREAM, LEG_STREAM, END_STREAM)
"""The streams whose messages are framed and counted by the virtual clock."""


def validate_run_id(run: str) -> str:
    """Return ``run`` if it is a valid key chunk, else raise ValueError naming it."""
    if not isinstance(run, str) or not RUN_ID_PATTERN.match(run):
        raise ValueError(f"run id must be 1-64 characters of [A-Za-z0-9_-] (got {run!r})")
    return run


CHUNK_PATTERN = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def validate_chunk(value: str, what: str = "key chunk") -> str:
    """Return ``value`` if it is one key chunk of ``[A-Za-z0-9_-]`` (1-64), else ValueError."""
    if not isinstance(value, str) or not CHUNK_PATTERN.match(value):
        raise ValueError(f"{what} must be 1-64 characters of [A-Za-z0-9_-] (got {value!r})")
    return value


def participant_name(pid: int) -> str:
    """Key chunk for a participant id: robots by number, the simulator as ``sim``."""
    return "sim" if pid == SIM_ID else str(int(pid))


def parse_participant(chunk: str) -> int:
    """Inverse of :func:`participant_name`; raises ValueError on anything else."""
    if chunk == "sim":
        return SIM_ID
    if not chunk.isdigit() or len(chunk) > 9:
        raise ValueError(f"not a participant key chunk: {chunk!r}")
    return int(chunk)


def root(run: str) -> str:
    return f"swarm/{validate_run_id(run)}"


def stream(run: str, name: str, sender: int) -> str:
    """Key of one sender on a counted stream (``radio``, ``sim/leg``, ``sim/end``)."""
    return f"{root(run)}/{name}/{participant_name(sender)}"


def stream_all(run: str, name: str) -> str:
    """Key expression matching every sender on a stream."""
    return f"{root(run)}/{name}/*"


def parse_stream_key(key: str) -> tuple[str, str, int] | None:
    """``swarm/<run>/<stream>/<sender>`` -> ``(run, stream, sender)``, or None for any other key
    (another layout, an unknown stream, a bad run id or sender)."""
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != "swarm" or not RUN_ID_PATTERN.match(parts[1]):
        return None
    stream = "/".join(parts[2:-1])
    if stream not in COUNTED_STREAMS:
        return None
    try:
        return parts[1], stream, parse_participant(parts[-1])
    except ValueError:
        return None


def replay(run: str, stream: str, sender: int) -> str:
    """Queryable of a sender's recent frames on a counted stream (refetch after an outage)."""
    return f"{root(run)}/replay/{stream}/{participant_name(sender)}"


def field(run: str) -> str:
    return f"{root(run)}/sim/field"


def knowledge(run: str, robot: int) -> str:
    return f"{root(run)}/robot/{int(robot)}/knowledge"


def report(run: str, robot: int) -> str:
    return f"{root(run)}/robot/{int(robot)}/report"


def clock(run: str, *chunks: str) -> str:
    return "/".join([root(run), "clock", *chunks])


def control(run: str, what: str) -> str:
    return f"{root(run)}/ctl/{what}"


def alive(run: str, pid: int) -> str:
    return f"{root(run)}/alive/{participant_name(pid)}"


def alive_all(run: str) -> str:
    return f"{root(run)}/alive/*"
