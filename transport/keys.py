"""The key-expression layout: everything one mission says lives under ``swarm/<run>/``.

Two missions on one machine (or one network) use different run ids and so never hear each
other. Build keys only through these functions so the layout is written down once.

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
```
"""

from __future__ import annotations

import re

__all__ = [
    "RUN_ID_PATTERN",
    "SIM_ID",
    "alive",
    "alive_all",
    "clock",
    "control",
    "field",
    "knowledge",
    "parse_participant",
    "participant_name",
    "report",
    "root",
    "stream",
    "stream_all",
    "validate_run_id",
]

RUN_ID_PATTERN = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
SIM_ID = -1  # participant id of the simulator (ordered before robots at equal times)


def validate_run_id(run: str) -> str:
    """Return ``run`` if it is a valid key chunk, else raise ValueError naming it."""
    if not isinstance(run, str) or not RUN_ID_PATTERN.match(run):
        raise ValueError(f"run id must be 1-64 characters of [A-Za-z0-9_-] (got {run!r})")
    return run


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
