"""``swarm certs init`` and the security options of ``hub``, ``sim``, ``agents`` and ``run``:
``--tls DIR``, ``--role NAME``, ``--zenoh-config FILE``, ``--insecure`` (``docs/security.md``).

The options become a :class:`transport.bus_config.BusConfig`: mutual TLS with the role's
certificate from DIR, the hub's access control built from ``DIR/roles.json``, a user's Zenoh
config file as the base our keys are inserted on top of.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from swarm.cli.argtypes import ID_RANGE, NONNEG_INT, POSITIVE_INT
from swarm.errors import UsageError

__all__ = [
    "COMMANDS",
    "add_client_options",
    "add_hub_options",
    "add_parsers",
    "add_tls_options",
    "agents_role",
    "client_config",
    "format_ids",
    "hub_config",
    "run_placement",
]

DEFAULT_PORT = 7447


def format_ids(ids: Sequence[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``0-2,5``."""
    out: list[str] = []
    ids = sorted(set(ids))
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        out.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ",".join(out)


def add_tls_options(p: argparse.ArgumentParser) -> None:
    """``--tls DIR`` and ``--zenoh-config FILE``."""
    p.add_argument(
        "--tls",
        type=Path,
        metavar="DIR",
        help="mutual TLS with the certificates of DIR (made by 'swarm certs init DIR')",
    )
    p.add_argument(
        "--zenoh-config",
        dest="zenoh_config",
        type=Path,
        metavar="FILE",
        help="a Zenoh config file (JSON5: TLS, user/password, access control, ...) to start "
        "from; our mode and endpoint keys are inserted on top",
    )


def add_hub_options(p: argparse.ArgumentParser) -> None:
    """``--tls``, ``--zenoh-config`` and ``--insecure`` of a command that listens."""
    add_tls_options(p)
    p.add_argument(
        "--insecure",
        action="store_true",
        help="allow listening beyond loopback without TLS (anyone reaching the port can join)",
    )


def add_client_options(p: argparse.ArgumentParser, default_role: str | None) -> None:
    """``--tls``, ``--role`` and ``--zenoh-config`` of a command that connects to a hub."""
    add_tls_options(p)
    p.add_argument(
        "--role",
        help="which certificate of DIR to use (default: "
        + (default_role or "the agents role hosting --robots, from DIR/roles.json")
        + ")",
    )


def _tls_dir(args: argparse.Namespace) -> Path | None:
    return getattr(args, "tls", None)


def _zenoh_file(args: argparse.Namespace) -> Path | None:
    return getattr(args, "zenoh_config", None)


def _file_has_acl(path: Path | None) -> bool:
    if path is None:
        return False
    from transport.bus_config import load_zenoh_file

    return load_zenoh_file(path).get_json("access_control/enabled").strip() == "true"


def hub_config(args: argparse.Namespace, listen: Sequence[str] = ()):
    """The hub's :class:`BusConfig` of ``swarm hub`` (or of the runner with ``--processes``).

    Args:
        args: ``tls``, ``zenoh_config``, ``insecure``.
        listen: endpoints given on the command line; default ``tls/127.0.0.1:7447`` with TLS,
            ``tcp/127.0.0.1:7447`` without, unless the Zenoh config file listens somewhere.

    Raises:
        UsageError: DIR lacks the hub's certificate or a roles file.
        ConfigError: unsafe or contradictory settings (see :class:`BusConfig`).
    """
    from swarm.certs import HUB, load_roles, role_files
    from transport.bus_config import BusConfig

    tls_dir, zfile = _tls_dir(args), _zenoh_file(args)
    kw: dict[str, Any] = {
        "zenoh_config": zfile,
        "insecure": bool(getattr(args, "insecure", False)),
    }
    if tls_dir is not None:
        kw["tls"] = role_files(tls_dir, HUB)
        if _file_has_acl(zfile):
            print(f"hub: access control from {zfile}, not from {tls_dir}", file=sys.stderr)
        else:
            kw["access_control"] = load_roles(tls_dir).access_control()
    config = BusConfig.hub(list(listen), **kw)
    if not config.listen:
        scheme = "tls" if tls_dir is not None else "tcp"
        config = BusConfig.hub([f"{scheme}/127.0.0.1:{DEFAULT_PORT}"], **kw)
    return config


def agents_role(tls_dir: Path, ids: Sequence[int], role: str | None) -> str:
    """The agents role whose certificate hosts robots ``ids``.

    With ``role`` given, it must host every id (when ``DIR/roles.json`` is there to say);
    otherwise the role hosting exactly ``ids`` is looked up in ``DIR/roles.json``.

    Raises:
        UsageError: no such role, or the role does not host some of ``ids`` (the hub would
            silently drop what those robots say).
    """
    from swarm.certs import ROLES_FILE, load_roles

    have_roles = (tls_dir / ROLES_FILE).is_file()
    if role is None and not have_roles:
        raise UsageError(
            f"{tls_dir} has no {ROLES_FILE} to say which certificate hosts robots "
            f"{format_ids(ids)}; pass --role agents-K"
        )
    if not have_roles:
        return role
    roles = load_roles(tls_dir)
    listing = ", ".join(f"{n}: {format_ids(r)}" for n, r in roles.agents.items())
    if role is None:
        found = roles.agents_for(ids)
        if found is None:
            raise UsageError(
                f"no certificate in {tls_dir} hosts exactly robots {format_ids(ids)} "
                f"({listing}); pass --robots of one role, or --role"
            )
        return found
    if role not in roles.agents:
        raise UsageError(f"{role!r} is not an agents role of {tls_dir} ({listing})")
    foreign = sorted(set(ids) - set(roles.agents[role]))
    if foreign:
        raise UsageError(
            f"--role {role} may not speak for robots {format_ids(foreign)} (it hosts "
            f"{format_ids(roles.agents[role])}; {listing})"
        )
    return role


def client_config(args: argparse.Namespace, connect: Sequence[str], role: str | None):
    """The :class:`BusConfig` of ``swarm sim`` / ``swarm agents``: a client of the hub.

    Args:
        args: ``tls``, ``zenoh_config``.
        connect: the hub's endpoints.
        role: the certificate to use with ``--tls`` (and the clock identity).

    Raises:
        UsageError: DIR lacks the role's certificate.
        ConfigError: contradictory settings (e.g. a tcp/ endpoint with TLS).
    """
    from swarm.certs import role_files
    from transport.bus_config import BusConfig

    tls_dir = _tls_dir(args)
    kw: dict[str, Any] = {"zenoh_config": _zenoh_file(args)}
    if tls_dir is not None:
        if role is None:
            raise UsageError("--tls needs --role")
        kw["tls"] = role_files(tls_dir, role)
        kw["identity"] = role
    return BusConfig.client(list(connect), **kw)


def run_placement(args: argparse.Namespace, n: int):
    """The placement of ``swarm run --processes P`` with ``--tls`` or ``--zenoh-config``, or
    None when neither is given (the plain :class:`SpawnedWorkers`).

    With ``--tls DIR`` the runner's session is the hub (the hub's certificate and access
    control) and worker k holds ``agents-k``'s certificate and hosts its robots, so
    ``DIR/roles.json`` must have P agents roles covering robots 0..n-1.

    Raises:
        UsageError: the options or the roles do not fit the mission.
    """
    tls_dir, zfile = _tls_dir(args), _zenoh_file(args)
    if tls_dir is None and zfile is None:
        return None
    flag = "--tls" if tls_dir is not None else "--zenoh-config"
    if args.processes < 1:
        raise UsageError(
            f"{flag} configures the links between processes; give --processes P (with no "
            "worker processes the mission runs on one in-process session, with no network)"
        )
    from swarm.mission.placement import SpawnedWorkers, split_robots

    hub = hub_config(args, ["tls/127.0.0.1:0" if tls_dir is not None else "tcp/127.0.0.1:0"])
    if tls_dir is None:
        shares = split_robots(n, args.processes)
        workers = [
            (ids, {"zenoh_config": zfile, "identity": f"agents-{k}"})
            for k, ids in enumerate(shares)
        ]
        return SpawnedWorkers(hub=hub, workers=workers)
    from swarm.certs import load_roles, role_files

    roles = load_roles(tls_dir)
    listing = ", ".join(f"{k}: {format_ids(r)}" for k, r in roles.agents.items())
    covered = sorted(i for ids in roles.agents.values() for i in ids)
    if covered != list(range(n)):
        raise UsageError(
            f"the agents roles of {tls_dir} ({listing}) must host robots 0-{n - 1} of this "
            f"mission, each once; make certificates with matching 'swarm certs init --agents'"
        )
    if len(roles.agents) != args.processes:
        raise UsageError(
            f"{tls_dir} has {len(roles.agents)} agents roles ({listing}): give --processes "
            f"{len(roles.agents)}, one worker per certificate"
        )
    # The runner's own session is the hub (the hub's certificate): access control does not
    # filter it, so the simulator and the coordinator need no certificate of their own here.
    workers = [
        (list(ids), {"tls": role_files(tls_dir, name), "identity": name, "zenoh_config": zfile})
        for name, ids in roles.agents.items()
    ]
    return SpawnedWorkers(hub=hub, workers=workers)


# -- swarm certs ----------------------------------------------------------------------------


def add_parsers(sub: Any) -> None:
    """Add ``certs`` (``certs init``) to the CLI's subparsers."""
    certs = sub.add_parser(
        "certs",
        help="make the certificates of a mission across machines (see docs/security.md)",
    )
    csub = certs.add_subparsers(dest="certs_command", required=True)
    init = csub.add_parser(
        "init",
        help="a CA and one certificate per role: hub, sim, agents-K, viewer-K; roles.json",
    )
    init.add_argument("dir", type=Path, help="where to write (keep ca.key here, private)")
    init.add_argument(
        "--agents",
        action="append",
        type=ID_RANGE,
        default=[],
        required=True,
        metavar="IDS",
        help="robot ids of one agents host, e.g. 0-4 (repeatable: agents-0, agents-1, ...)",
    )
    init.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME_OR_IP",
        help="a name or address clients dial the hub at (repeatable; localhost and "
        "127.0.0.1 are always in)",
    )
    init.add_argument("--viewers", type=NONNEG_INT, default=1, help="read-only roles (1)")
    init.add_argument("--days", type=POSITIVE_INT, default=365, help="validity (365)")
    init.add_argument("--force", action="store_true", help="replace an existing CA in DIR")


def cmd_certs(args: argparse.Namespace) -> int:
    from swarm.certs import init_certs, load_roles

    written = init_certs(
        args.dir,
        args.agents,
        hosts=args.host,
        viewers=args.viewers,
        days=args.days,
        force=args.force,
    )
    roles = load_roles(args.dir)
    for p in written:
        print(f"wrote {p}", file=sys.stderr)
    for name, ids in roles.agents.items():
        print(f"{name}: robots {format_ids(ids)}", file=sys.stderr)
    print(
        f"keep {args.dir}/ca.key private; give each machine ca.pem, roles.json and its "
        "role's .pem and .key (docs/security.md)",
        file=sys.stderr,
    )
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {"certs": cmd_certs}
