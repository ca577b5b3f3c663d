"""Real processes for tests: the parts of the ``swarm`` command (hub, simulator, agents) started
as separate interpreters, with handles to wait on, read and stop them.

Each process writes its stdout and stderr to files (never pipes: a chatty child can't block on a
full pipe), and runs ``python -m swarm.cli`` with this interpreter, so it sees the same installed
packages - plus this process's extra import paths (a test directory, a source checkout), so that
a policy class defined next to a test can be imported there by its path.

Cheap to import: no Zenoh, numpy or pydantic until a result is parsed.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "HubProcess",
    "ProcessGroup",
    "SwarmProcess",
    "fault_list",
    "free_endpoint",
    "free_port",
    "mission_args",
    "new_run_id",
    "policy_arg",
    "run_swarm",
    "start_hub",
    "swarm_env",
]

SWARM = (sys.executable, "-m", "swarm.cli")
"""How a part is started: the ``swarm`` command of this interpreter."""
STOP_WAIT_S = 10.0
"""How long a process may take to exit after SIGTERM before it is killed."""

_count = itertools.count()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (the OS picks it; another process could still take
    it before it is used: prefer listening on port 0 and reading the port back, as
    :func:`start_hub` and ``swarm_hub`` do, where the listener allows it).

    Args:
        host: the address to bind.

    Returns:
        The port number.
    """
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_endpoint(host: str = "127.0.0.1") -> str:
    """``tcp/127.0.0.1:PORT`` on a free port (see :func:`free_port`)."""
    return f"tcp/{host}:{free_port(host)}"


def new_run_id(scenario: Any = "run", seed: int = 0) -> str:
    """A run id unique to this call, shaped as the runner's own (``MissionSpec.new_run_id``).

    Every message carries the run id, so the byte counts of a result depend on its length: a
    mission across processes started with this id compares equal to one ``mission()`` ran.

    Args:
        scenario: a scenario name, a path to a TOML file, or a scenario object.
        seed: the mission's seed.

    Returns:
        ``<scenario name, at most 24 characters>-<seed>-<10 hex digits>``.
    """
    name = getattr(scenario, "name", None)
    if name is None:
        text = str(scenario)
        if text.endswith(".toml") or os.sep in text:
            from scenarios import load_scenario

            name = load_scenario(Path(text)).name
        else:
            name = text
    return f"{str(name)[:24]}-{int(seed)}-{uuid.uuid4().hex[:10]}".replace(".", "_")


def swarm_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a part: this one, unbuffered, with this process's import paths that a
    new interpreter would not have (a test directory, a source checkout) on ``PYTHONPATH``.

    Args:
        extra: variables to set on top.

    Returns:
        A new environment mapping.
    """
    env = dict(os.environ)
    prefixes = {os.path.realpath(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix) if p}
    ours = [
        p
        for p in sys.path
        if p
        and os.path.isdir(p)
        and not any(
            os.path.realpath(p) == q or os.path.realpath(p).startswith(q + os.sep) for q in prefixes
        )
    ]
    if env.get("PYTHONPATH"):
        ours.append(env["PYTHONPATH"])
    if ours:
        env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(ours))
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra or {})
    return env


def policy_arg(policy: Any) -> str | None:
    """A policy as the command line names it: a name or import path as given, a class by its
    import path ``module:QualName``.

    Raises:
        ValueError: a class another process cannot import by its path (defined in a function
            or in ``__main__``).
    """
    if policy is None or isinstance(policy, str):
        return policy
    if isinstance(policy, type):
        module, qualname = policy.__module__, policy.__qualname__
        if "<locals>" in qualname or module in ("__main__", "__mp_main__"):
            where = "a function" if "<locals>" in qualname else module
            raise ValueError(
                f"policy class {qualname} is defined in {where}, so another process cannot "
                "import it by its path; define it at the top level of an importable module"
            )
        return f"{module}:{qualname}"
    raise TypeError(
        f"'policy' must be a name, an import path 'package.module:Class' or a class "
        f"(got {type(policy).__name__})"
    )


def _fault_args(faults: Any) -> list[str]:
    if faults is None:
        return []
    if isinstance(faults, str):
        return [faults]
    if isinstance(faults, Mapping):
        return [f"{k}={_value_text(v)}" for k, v in faults.items()]
    return [str(f) for f in faults]


def _value_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def fault_list(faults: Any) -> list[str]:
    """Faults as ``KEY=VALUE`` strings: from a list of them, one string, or a mapping
    (``{"loss": 0.3, "crash": "2@30"}``)."""
    return _fault_args(faults)


def _id_text(ids: Any) -> str:
    if isinstance(ids, str):
        return ids
    if isinstance(ids, int):
        return str(ids)
    return ",".join(str(int(i)) for i in ids)


def mission_args(
    scenario: Any,
    *,
    robots: int | None = None,
    seed: int | None = 0,
    policy: Any = None,
    params: Mapping[str, Any] | None = None,
    faults: Any = None,
    clock: str = "virtual",
    speed: float | None = None,
    t_max: float | None = None,
    scenario_dir: Path | None = None,
    count_flag: str = "--robots",
) -> list[str]:
    """The command-line arguments of a mission's options (``swarm run/sim/agents``).

    Args:
        scenario: a built-in name, a TOML path, or a scenario object (written as TOML to
            ``scenario_dir``).
        robots: the swarm size (``count_flag``: ``--robots``, ``--swarm-size`` for agents).
        seed, policy, params, faults, clock, speed, t_max: as for ``mission``.
        scenario_dir: where a scenario object is written (default: a new temporary folder).
        count_flag: the flag of the swarm size.

    Returns:
        ``[SCENARIO, --seed, ..., ...]``.
    """
    if isinstance(scenario, str | os.PathLike):
        where = str(scenario)
    else:
        from scenarios import dumps_scenario

        folder = scenario_dir or Path(tempfile.mkdtemp(prefix="swarm-scenario-"))
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{scenario.name}-{next(_count)}.toml"
        path.write_text(dumps_scenario(scenario))
        where = str(path)
    out = [where, "--clock", clock]
    if robots is not None:
        out += [count_flag, str(int(robots))]
    if seed is not None:
        out += ["--seed", str(int(seed))]
    name = policy_arg(policy)
    if name is not None:
        out += ["--policy", name]
    for k, v in (params or {}).items():
        out += ["--param", f"{k}={_value_text(v)}"]
    for f in _fault_args(faults):
        out += ["--fault", f]
    if speed is not None:
        out += ["--speed", repr(float(speed))]
    if t_max is not None:
        out += ["--t-max", repr(float(t_max))]
    return out


class SwarmProcess:
    """One ``python -m swarm.cli ...`` process, its output in files.

    Args:
        args: the command's arguments (``["agents", "smoke", ...]``).
        name: a short name for messages and file names (default: the command).
        log_dir: where ``<name>-<n>.out`` / ``.err`` go (default: a new temporary folder).
        env: the environment (default: :func:`swarm_env`).
        cwd: the working directory.
        run: the mission's run id, if it takes part in one (for messages and pairing).
    """

    def __init__(
        self,
        args: Sequence[str],
        *,
        name: str | None = None,
        log_dir: Path | None = None,
        env: Mapping[str, str] | None = None,
        cwd: str | os.PathLike[str] | None = None,
        run: str | None = None,
    ) -> None:
        self.args = [str(a) for a in args]
        self.name = name or (self.args[0] if self.args else "swarm")
        self.run = run
        folder = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="swarm-"))
        folder.mkdir(parents=True, exist_ok=True)
        stem = f"{self.name}-{next(_count)}"
        self.stdout_path = folder / f"{stem}.out"
        self.stderr_path = folder / f"{stem}.err"
        self._env = dict(env) if env is not None else swarm_env()
        self._cwd = cwd
        self.popen = self._start()

    def _start(self) -> subprocess.Popen:
        with open(self.stdout_path, "ab") as out, open(self.stderr_path, "ab") as err:
            return subprocess.Popen(
                [*SWARM, *self.args], stdout=out, stderr=err, env=self._env, cwd=self._cwd
            )

    # -- state ------------------------------------------------------------------------------

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        """The exit status (negative: killed by that signal), or None while it runs."""
        return self.popen.poll()

    def running(self) -> bool:
        return self.popen.poll() is None

    @property
    def stdout(self) -> str:
        """Everything it printed on stdout so far."""
        return self.stdout_path.read_text(errors="replace")

    @property
    def stderr(self) -> str:
        """Everything it printed on stderr so far (progress, logs, ``error:`` lines)."""
        return self.stderr_path.read_text(errors="replace")

    def tail(self, lines: int = 20) -> str:
        """The last ``lines`` lines of its stderr, for failure messages."""
        return "\n".join(self.stderr.splitlines()[-lines:])

    def __repr__(self) -> str:
        state = "running" if self.running() else f"exit {self.returncode}"
        return f"<SwarmProcess {self.name} pid={self.pid} {state}>"

    # -- waiting ----------------------------------------------------------------------------

    def wait(self, timeout: float = 60.0) -> int:
        """Wait for it to exit.

        Returns:
            The exit status.

        Raises:
            TimeoutError: still running after ``timeout`` seconds (it keeps running; the
                fixture stops it at teardown).
        """
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise TimeoutError(
                f"{self.name} (pid {self.pid}) did not exit within {timeout:g} s; stderr:\n"
                f"{self.tail()}"
            ) from None

    def wait_for_output(self, text: str, timeout: float = 30.0, *, stream: str = "stderr") -> str:
        """Wait until a line containing ``text`` appears on ``stream``; returns that line.

        Raises:
            AssertionError: the process exited first.
            TimeoutError: no such line within ``timeout`` seconds.
        """
        path = self.stderr_path if stream == "stderr" else self.stdout_path
        deadline = time.monotonic() + timeout
        while True:
            for line in path.read_text(errors="replace").splitlines():
                if text in line:
                    return line
            if not self.running():
                raise AssertionError(
                    f"{self.name} exited with status {self.returncode} before printing "
                    f"{text!r}; stderr:\n{self.tail()}"
                )
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"{self.name} printed no {text!r} within {timeout:g} s; stderr:\n{self.tail()}"
                )
            time.sleep(0.05)

    def json(self, timeout: float = 120.0) -> dict[str, Any]:
        """Wait for it to exit and read the one JSON object it printed (``--json``).

        Raises:
            TimeoutError: as :meth:`wait`.
            AssertionError: it printed no JSON object on stdout.
        """
        status = self.wait(timeout)
        lines = [ln for ln in self.stdout.splitlines() if ln.lstrip().startswith("{")]
        if not lines:
            raise AssertionError(
                f"{self.name} exited with status {status} and printed no JSON result; "
                f"stderr:\n{self.tail()}"
            )
        return json.loads(lines[-1])

    def result(self, timeout: float = 120.0) -> Any:
        """Wait for it to exit and parse its ``--json`` result (``swarm sim``, ``swarm run``).

        An aborted mission exits 1 and still prints its partial result: it is returned (look
        at ``status``).

        Returns:
            The :class:`~swarm.mission.MissionResult`.

        Raises:
            TimeoutError: as :meth:`wait`.
            AssertionError: no JSON result on stdout.
        """
        from swarm.mission.result import MissionResult

        return MissionResult.model_validate(self.json(timeout))

    # -- stopping ---------------------------------------------------------------------------

    def send_signal(self, sig: int) -> None:
        if self.running():
            self.popen.send_signal(sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL it (a crash: no clean-up runs) and reap it."""
        if self.running():
            self.popen.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(timeout=STOP_WAIT_S)

    def stop(self, timeout: float = STOP_WAIT_S) -> int | None:
        """Stop it if it runs: SIGTERM, then SIGKILL after ``timeout`` seconds.

        Returns:
            Its exit status.
        """
        if self.running():
            self.popen.terminate()
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.popen.poll()


class HubProcess(SwarmProcess):
    """A ``swarm hub`` process; :attr:`endpoint` is where it listens (read from its output).

    Args:
        args: more ``swarm hub`` arguments (``--tls DIR``, ``--listen ...``).
        endpoint: where to listen (default: port 0 on 127.0.0.1, the real port read back,
            unless ``args`` say where: ``--listen``, or ``--tls`` / ``--zenoh-config`` with
            their own defaults).
        timeout_s: how long it may take to start listening.
        other keywords: as :class:`SwarmProcess`.

    Raises:
        AssertionError, TimeoutError: it did not start listening.
    """

    def __init__(
        self,
        args: Sequence[str] = (),
        *,
        endpoint: str | None = None,
        timeout_s: float = 30.0,
        **kw: Any,
    ) -> None:
        args = list(args)
        if endpoint is not None:
            args = ["--listen", endpoint, *args]
        elif not {"--listen", "--tls", "--zenoh-config"} & set(args):
            args = ["--listen", "tcp/127.0.0.1:0", *args]
        self._timeout_s = timeout_s
        super().__init__(["hub", *args], name=kw.pop("name", "hub"), **kw)
        self.endpoint = self._listening()

    def _listening(self) -> str:
        try:
            line = self.wait_for_output("hub listening on ", self._timeout_s)
        except BaseException:
            self.kill()
            raise
        return line.split("hub listening on ", 1)[1].split(",")[0].split()[0]

    @property
    def endpoints(self) -> list[str]:
        return [self.endpoint]

    def restart(self, *, delay_s: float = 0.0) -> HubProcess:
        """Kill it (SIGKILL) and start it again on the same endpoint (a hub crash and restart).

        Returns:
            self, running again.
        """
        self.kill()
        time.sleep(delay_s)
        args = list(self.args)
        if "--listen" in args:
            args[args.index("--listen") + 1] = self.endpoint
        else:
            args += ["--listen", self.endpoint]
        self.args = args
        self.popen = self._start()
        self.endpoint = self._listening()
        return self


def start_hub(*args: str, endpoint: str | None = None, **kw: Any) -> HubProcess:
    """Start a ``swarm hub`` process and wait until it listens (see :class:`HubProcess`)."""
    return HubProcess(args, endpoint=endpoint, **kw)


def run_swarm(
    *args: str,
    timeout: float = 120.0,
    cwd: str | os.PathLike[str] | None = None,
    env: Mapping[str, str] | None = None,
) -> subprocess.CompletedProcess:
    """Run one ``swarm`` command in a new interpreter to its end, capturing its output.

    Args:
        args: the command's arguments (``"run", "smoke", "--json"``).
        timeout: wall-time limit, seconds.
        cwd: the working directory.
        env: variables set on top of :func:`swarm_env`'s environment.

    Returns:
        The completed process (``returncode``, ``stdout``, ``stderr`` as text).

    Raises:
        subprocess.TimeoutExpired: it ran longer than ``timeout`` seconds (it is killed).
    """
    return subprocess.run(
        [*SWARM, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=swarm_env(env),
    )


class ProcessGroup:
    """The processes one test started; :meth:`stop_all` (the fixtures' teardown) stops those
    still running, whatever happened in the test.

    Args:
        log_dir: where the processes' output files go (default: a new temporary folder).
    """

    def __init__(self, log_dir: Path | None = None) -> None:
        self.log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="swarm-"))
        self.processes: list[SwarmProcess] = []

    def add(self, proc: SwarmProcess) -> SwarmProcess:
        self.processes.append(proc)
        return proc

    def start(self, *args: str, name: str | None = None, run: str | None = None) -> SwarmProcess:
        """Start ``swarm ARGS...``."""
        return self.add(SwarmProcess(args, name=name, log_dir=self.log_dir, run=run))

    def hub(self, *args: str, endpoint: str | None = None) -> HubProcess:
        """Start a ``swarm hub`` and wait until it listens."""
        proc = HubProcess(args, endpoint=endpoint, log_dir=self.log_dir)
        self.add(proc)
        return proc

    def agents(
        self,
        hub: str | Iterable[str],
        scenario: Any,
        run: str,
        *,
        robots: Any = None,
        swarm_size: int | None = None,
        args: Sequence[str] = (),
        **options: Any,
    ) -> SwarmProcess:
        """Start ``swarm agents SCENARIO --connect HUB --run RUN --robots IDS ...``.

        Args:
            hub: the hub's endpoint (or endpoints).
            scenario: a built-in name, a TOML path or a scenario object.
            run: the run id shared with the simulator.
            robots: the robot ids to host: ``"0-4"``, a range, a list (default: all).
            swarm_size: the swarm size (default: the scenario's).
            args: more arguments, as is.
            options: the mission's options (``seed``, ``policy``, ``params``, ``faults``,
                ``clock``, ``speed``, ``t_max``), as for ``mission``; they must match the
                simulator's.
        """
        if robots is None:
            n = swarm_size
            if n is None:
                n = _scenario_of(scenario).robots.count
            robots = range(n)
        argv = ["agents", *mission_args(
            scenario, robots=swarm_size, count_flag="--swarm-size",
            scenario_dir=self.log_dir, **options,
        )]  # fmt: skip
        argv += [*_connect_args(hub), "--run", run, "--robots", _id_text(robots), *args]
        return self.start(*argv, name="agents", run=run)

    def simulator(
        self,
        hub: str | Iterable[str],
        scenario: Any,
        run: str | None = None,
        *,
        robots: int | None = None,
        out: str | os.PathLike[str] | None = None,
        args: Sequence[str] = (),
        **options: Any,
    ) -> SwarmProcess:
        """Start ``swarm sim SCENARIO --connect HUB --run RUN --json ...``: the simulator, the
        clock coordinator and the referee; :meth:`SwarmProcess.result` reads its result.

        Args:
            hub: the hub's endpoint (or endpoints).
            scenario: a built-in name, a TOML path or a scenario object.
            run: the run id (default: a new one, shaped as the runner's: see
                :func:`new_run_id`); the handle's ``run``.
            robots: the swarm size (default: the scenario's).
            out: ``--out DIR`` (result.json, legs.csv, messages.csv).
            args: more arguments, as is.
            options: the mission's options, as for :meth:`agents`.
        """
        if run is None:
            seed = options.get("seed")
            run = new_run_id(scenario, seed if seed is not None else _scenario_of(scenario).seed)
        argv = ["sim", *mission_args(scenario, robots=robots, scenario_dir=self.log_dir, **options)]
        argv += [*_connect_args(hub), "--run", run, "--json"]
        if out is not None:
            argv += ["--out", str(out)]
        return self.start(*argv, *args, name="sim", run=run)

    def stop_all(self) -> None:
        """Stop every process still running (SIGTERM, then SIGKILL), newest first."""
        for proc in reversed(self.processes):
            with contextlib.suppress(Exception):
                proc.stop()

    def report(self) -> str:
        """Each process's command, exit status and stderr tail (shown when a test fails)."""
        parts = []
        for p in self.processes:
            parts.append(f"--- {p.name} (exit {p.returncode}): swarm {' '.join(p.args)}")
            tail = p.tail(15)
            if tail:
                parts.append(tail)
        return "\n".join(parts)


def _connect_args(hub: str | Iterable[str]) -> list[str]:
    endpoints = [hub] if isinstance(hub, str) else list(hub)
    out: list[str] = []
    for e in endpoints:
        out += ["--connect", str(e)]
    return out


def _scenario_of(scenario: Any) -> Any:
    if hasattr(scenario, "robots"):
        return scenario
    from scenarios import load_scenario

    return load_scenario(scenario)
