"""How a process's Zenoh session connects: :class:`BusConfig`, checked before Zenoh sees it.

Modes: ``embedded`` (one process, no network), ``hub`` (a router others connect to), ``client``
(connects to a hub), ``peer`` (a gossip mesh). Endpoints are checked here, so a missing protocol
or an unknown one is one clear error rather than a Zenoh trace.

Security (``docs/security.md``): :class:`TlsFiles` turns on mutual TLS through Zenoh's own TLS
configuration (every side proves itself with a certificate of the mission's CA); a hub may carry
Zenoh's ``access_control`` (which key expressions each certificate may use, built by
:func:`transport.access.access_control`); and a user's own Zenoh config file (``zenoh_config``:
TLS, user/password, access control, ...) is the base our own keys are inserted on top of.
Listening beyond the loopback interface without TLS is refused unless ``insecure`` is set.
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import stat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh

from transport import keys
from transport.errors import ConfigError

__all__ = [
    "MAX_ENDPOINTS",
    "PROTOCOLS",
    "SECURE_PROTOCOLS",
    "BusConfig",
    "Mode",
    "TlsFiles",
    "check_endpoint",
    "is_loopback",
    "load_zenoh_file",
]

Mode = Literal["embedded", "hub", "client", "peer"]
_ZENOH_MODE = {"embedded": "peer", "hub": "router", "client": "client", "peer": "peer"}
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""How often a session asks again for an endpoint it lost (Zenoh's ``connect/retry``): from
250 ms up to once a second. Zenoh's own default (1 s doubling to 4 s) kept a hub restart of 1 s
an outage of 3 s for every client, 60 s of mission time at 20x; a TCP connect attempt a
second is nothing. Not set when the user gives a Zenoh file (theirs decides)."""
PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
"""Zenoh link protocols an endpoint may name (``tcp/127.0.0.1:7447``)."""
SECURE_PROTOCOLS = ("tls", "quic")
"""Protocols whose links are encrypted and authenticated by certificates."""
MAX_ENDPOINTS = 64
_LISTENING_MODES = ("hub", "peer")


def check_endpoint(endpoint: str, role: str = "endpoint") -> str:
    """Return ``endpoint`` if it looks like ``PROTOCOL/ADDRESS``, else raise ConfigError.

    Catches the common mistakes before Zenoh does (with a long trace): a missing protocol
    (``127.0.0.1:7447``), an unknown one, an empty address.

    Args:
        endpoint: the endpoint text.
        role: what it is, for the message (``listen endpoint``).

    Returns:
        ``endpoint`` unchanged.

    Raises:
        ConfigError: the endpoint is malformed.
    """
    if not isinstance(endpoint, str) or len(endpoint) > 512:
        raise ConfigError(f"{role} must be a string like 'tcp/127.0.0.1:7447' (got {endpoint!r})")
    proto, sep, address = endpoint.partition("/")
    if not sep:
        raise ConfigError(
            f"{role} {endpoint!r} has no protocol; write it as 'tcp/{endpoint}' "
            f"(protocols: {', '.join(PROTOCOLS)})"
        )
    if proto not in PROTOCOLS:
        raise ConfigError(
            f"{role} {endpoint!r}: unknown protocol {proto!r} (expected one of "
            f"{', '.join(PROTOCOLS)})"
        )
    if not address.split("#", 1)[0]:
        raise ConfigError(f"{role} {endpoint!r} has no address after '{proto}/'")
    return endpoint


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` can only be reached from this machine.

    Loopback addresses (``127.0.0.0/8``, ``::1``), the name ``localhost`` and Unix sockets are;
    ``0.0.0.0``, ``[::]`` (every interface), other names and other addresses are not.

    Args:
        endpoint: a checked endpoint, ``PROTOCOL/ADDRESS[#options]``.

    Returns:
        True for a local-only endpoint.
    """
    proto, _, address = endpoint.partition("/")
    if proto == "unixsock-stream":
        return True
    host = address.split("#", 1)[0].split("?", 1)[0]
    if host.startswith("["):  # [::1]:7447
        host = host[1:].partition("]")[0]
    elif host.count(":") == 1:  # 127.0.0.1:7447, localhost:7447
        host = host.rsplit(":", 1)[0]
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to any interface


_ZENOH_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?\s*$")


def _zenoh_reason(exc: BaseException) -> str:
    """A Zenoh error on one line, without the Rust source location it ends with."""
    return _ZENOH_LOCATION.sub("", " ".join(str(exc).split())) or type(exc).__name__


def load_zenoh_file(path: str | Path) -> zenoh.Config:
    """Read a user's Zenoh configuration file (JSON5), as ``zenoh.Config.from_file`` does.

    Args:
        path: the file. Relative paths inside it (certificates, a password dictionary) are read
            by Zenoh relative to the working directory of the process.

    Returns:
        A new ``zenoh.Config``.

    Raises:
        ConfigError: the file is missing, unreadable, or Zenoh refuses it (the message keeps
            Zenoh's reason and position, on one line).
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"Zenoh config file {str(p)!r} does not exist (or is not a file)")
    try:
        return zenoh.Config.from_file(str(p))
    except Exception as exc:  # zenoh.ZError
        raise ConfigError(f"Zenoh config file {str(p)!r}: {_zenoh_reason(exc)}") from None


def _get(config: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(config.get_json(key))
    except Exception:
        return None


def _file_endpoints(config: zenoh.Config, kind: str, zmode: str) -> tuple[str, ...]:
    """The ``kind`` (``listen``/``connect``) endpoints a user's file sets for ``zmode``.

    Zenoh's built-in default (a router listens on ``tcp/[::]:7447``, every interface) does not
    count as set: the default must not open a port the user did not ask for.
    """
    raw = _get(config, f"{kind}/endpoints")
    if raw is None or raw == _get(zenoh.Config(), f"{kind}/endpoints"):
        return ()
    if isinstance(raw, dict):  # mode-dependent: {router: [...], peer: [...], client: [...]}
        raw = raw.get(zmode, [])
    if not isinstance(raw, list):
        return ()
    return tuple(str(e) for e in raw)


def _merge(first: Sequence[str], second: Sequence[str]) -> tuple[str, ...]:
    return tuple(dict.fromkeys([*first, *second]))


@dataclass(frozen=True)
class TlsFiles:
    """The mission's certificate authority and one role's certificate and private key (PEM).

    Made by ``swarm certs init`` (:mod:`swarm.certs`); paths are made absolute, because Zenoh
    reads relative paths from the process's working directory.

    Attributes:
        ca: the CA certificate every side trusts (``ca.pem``).
        cert: this side's certificate (``<role>.pem``), signed by the CA.
        key: this side's private key (``<role>.key``); must not be readable by group or others.

    Raises:
        ConfigError: a file is missing, or the key is readable by others (as ``ssh`` refuses
            such a key: anyone who can read it can act as this role).
    """

    ca: Path
    cert: Path
    key: Path

    def __post_init__(self) -> None:
        for name in ("ca", "cert", "key"):
            p = Path(getattr(self, name)).expanduser().resolve()
            if not p.is_file():
                raise ConfigError(f"TLS {name} file {str(p)!r} does not exist")
            object.__setattr__(self, name, p)
        if os.name == "posix":
            mode = stat.S_IMODE(self.key.stat().st_mode)
            if mode & 0o077:
                raise ConfigError(
                    f"private key {str(self.key)!r} is readable by others (mode {mode:04o}); "
                    f"run 'chmod 600 {self.key}'"
                )

    def to_json5(self) -> dict[str, Any]:
        """The ``transport/link/tls`` table: mutual TLS, both as listener and as connector."""
        return {
            "root_ca_certificate": str(self.ca),
            "listen_certificate": str(self.cert),
            "listen_private_key": str(self.key),
            "connect_certificate": str(self.cert),
            "connect_private_key": str(self.key),
            "enable_mtls": True,
            # The hub's certificate must name the address clients dial (swarm certs --host).
            "verify_name_on_connect": True,
        }


@dataclass(frozen=True)
class BusConfig:
    """How this process's Zenoh session connects.

    Attributes:
        mode: ``"embedded"`` (peer with no endpoints: one process, no network), ``"hub"``
            (router listening, for clients to connect to), ``"client"`` (connects to a hub),
            ``"peer"`` (gossip mesh: listens and connects to a seed).
        listen: endpoints to listen on, e.g. ``"tcp/127.0.0.1:0"`` (port 0 picks a free port;
            read the real one from :attr:`Bus.locators`); with ``zenoh_config``, the file's
            own come first.
        connect: endpoints to connect to (a hub, or a mesh seed); with ``zenoh_config``, the
            file's own come first.
        multicast_scouting: discover sessions by UDP multicast (off: test runs on one machine
            would otherwise discover each other).
        gossip: gossip scouting (needed by a peer mesh).
        lease_ms: link lease; a hung peer is declared dead after about one lease.
        tls: mutual TLS with these files; every endpoint must then be ``tls/`` (or ``quic/``).
        identity: the role this session acts as (``sim``, ``agents-0``, ...: the common name
            of its certificate); clock hosts put it first in their keys so that the hub's access
            control can bind them (None: no role, ``anon``).
        zenoh_config: a user's Zenoh config file (JSON5) to start from; our keys (mode,
            endpoints, scouting, TLS, access control, ...) are inserted on top of it, and its
            own listen/connect endpoints are merged into ``listen``/``connect``.
        access_control: Zenoh's ``access_control`` table for a hub (see
            :func:`transport.access.access_control`); None leaves the file's (or none).
        insecure: allow listening on a non-loopback address without TLS (anyone who reaches
            the port can then join, listen and speak as any robot).

    Raises:
        ConfigError: contradictory or unsafe settings, a bad endpoint or config file.
    """

    mode: Mode = "embedded"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = False
    lease_ms: int | None = None
    tls: TlsFiles | None = None
    identity: str | None = None
    zenoh_config: Path | None = None
    access_control: Mapping[str, Any] | None = field(default=None, hash=False)
    insecure: bool = False
    _file_tls: bool = field(default=False, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.mode not in _ZENOH_MODE:
            raise ConfigError(f"'mode' must be one of {sorted(_ZENOH_MODE)} (got {self.mode!r})")
        object.__setattr__(self, "listen", tuple(self.listen))
        object.__setattr__(self, "connect", tuple(self.connect))
        if len(self.listen) + len(self.connect) > MAX_ENDPOINTS:
            raise ConfigError(f"at most {MAX_ENDPOINTS} endpoints (got more)")
        for e in self.listen:
            check_endpoint(e, "listen endpoint")
        for e in self.connect:
            check_endpoint(e, "connect endpoint")
        if self.identity is not None:
            try:
                keys.validate_chunk(self.identity, "identity")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
        if self.tls is not None and not isinstance(self.tls, TlsFiles):
            raise ConfigError(f"'tls' must be TlsFiles (got {type(self.tls).__name__})")
        if self.zenoh_config is not None:
            object.__setattr__(self, "zenoh_config", Path(self.zenoh_config).expanduser())
            self._read_file()
        if self.mode == "embedded" and (self.listen or self.connect):
            raise ConfigError(
                "an 'embedded' bus has no endpoints (got listen="
                f"{list(self.listen)}, connect={list(self.connect)}); use mode 'hub' or 'peer'"
            )
        if self.mode == "embedded" and self.tls is not None:
            raise ConfigError("an 'embedded' bus has no links to secure; drop the TLS files")
        if self.mode == "client" and not self.connect:
            raise ConfigError("a 'client' bus needs 'connect' endpoints (got none)")
        if self.lease_ms is not None and self.lease_ms <= 0:
            raise ConfigError(f"'lease_ms' must be a positive int (got {self.lease_ms!r})")
        if self.access_control is not None and self.mode != "hub":
            raise ConfigError("access control is enforced by the hub; only a 'hub' bus takes it")
        self._check_security()

    def _read_file(self) -> None:
        cfg = load_zenoh_file(self.zenoh_config)
        zmode = _ZENOH_MODE[self.mode]
        listen = _file_endpoints(cfg, "listen", zmode) if self.mode in _LISTENING_MODES else ()
        connect = _file_endpoints(cfg, "connect", zmode) if self.mode != "embedded" else ()
        for e in listen:
            check_endpoint(e, f"listen endpoint of {self.zenoh_config}")
        for e in connect:
            check_endpoint(e, f"connect endpoint of {self.zenoh_config}")
        tls = any(
            _get(cfg, f"transport/link/tls/{k}") is not None
            for k in ("root_ca_certificate", "root_ca_certificate_base64")
        )
        # The file's endpoints come first and ours are added: the session uses both.
        object.__setattr__(self, "listen", _merge(listen, self.listen))
        object.__setattr__(self, "connect", _merge(connect, self.connect))
        object.__setattr__(self, "_file_tls", tls)

    def _check_security(self) -> None:
        ours = (*self.listen, *self.connect)
        if self.tls is not None:
            plain = [e for e in ours if not e.startswith(tuple(p + "/" for p in SECURE_PROTOCOLS))]
            if plain:
                proto, _, rest = plain[0].partition("/")
                raise ConfigError(
                    f"{plain[0]!r}: with TLS certificates every endpoint is a TLS one "
                    f"(write 'tls/{rest}'); a plain {proto} link would let clients in "
                    "without a certificate"
                )
        secure_ok = self.tls is not None or self._file_tls
        tls = [e for e in (*self.listen, *self.connect) if e.startswith(("tls/", "quic/"))]
        if tls and not secure_ok:
            raise ConfigError(
                f"{tls[0]!r}: TLS endpoints need certificates, which this bus was not given "
                "(pass --tls DIR, made by 'swarm certs init DIR', or a --zenoh-config with "
                "transport/link/tls; see docs/security.md)"
            )
        if self.mode in _LISTENING_MODES and not self.insecure:
            exposed = [
                e
                for e in self.listen
                if not e.startswith(tuple(p + "/" for p in SECURE_PROTOCOLS)) and not is_loopback(e)
            ]
            if exposed:
                raise ConfigError(
                    f"listening on {exposed[0]!r} without TLS lets anyone who can reach it join "
                    "the mission, read it and speak as any robot; use TLS (swarm certs init DIR, "
                    "then --tls DIR and a tls/ endpoint; see docs/security.md), listen on "
                    "127.0.0.1 only, or pass --insecure on a network you trust"
                )

    @classmethod
    def embedded(cls) -> BusConfig:
        """One process, no network."""
        return cls(mode="embedded")

    @classmethod
    def hub(cls, listen: Sequence[str] = ("tcp/127.0.0.1:0",), **kw: Any) -> BusConfig:
        """A router listening on ``listen`` (other fields as keywords)."""
        return cls(mode="hub", listen=tuple(listen), **kw)

    @classmethod
    def client(cls, connect: Sequence[str], **kw: Any) -> BusConfig:
        """A client of the hub at ``connect`` (other fields as keywords)."""
        return cls(mode="client", connect=tuple(connect), **kw)

    @classmethod
    def peer(
        cls, listen: Sequence[str] = ("tcp/127.0.0.1:0",), connect: Sequence[str] = (), **kw: Any
    ) -> BusConfig:
        """A peer of a gossip mesh, listening on ``listen`` and seeded by ``connect``."""
        kw.setdefault("gossip", True)
        return cls(mode="peer", listen=tuple(listen), connect=tuple(connect), **kw)

    def to_zenoh(self) -> zenoh.Config:
        """The ``zenoh.Config`` for this configuration.

        Starts from the user's file when there is one (else Zenoh's defaults) and inserts our
        keys on top: mode, the merged endpoints, scouting, shared memory off, the admin space
        (to read back port-0 locators), the lease, the TLS files and the access control.

        Raises:
            ConfigError: the user's file can no longer be read, or Zenoh refuses a value.
        """
        c = load_zenoh_file(self.zenoh_config) if self.zenoh_config else zenoh.Config()
        settings: list[tuple[str, Any]] = [
            ("mode", _ZENOH_MODE[self.mode]),
            ("listen/endpoints", list(self.listen)),
            ("connect/endpoints", list(self.connect)),
            ("scouting/multicast/enabled", self.multicast_scouting),
            ("scouting/gossip/enabled", self.gossip),
            ("scouting/delay", 0),
            ("transport/shared_memory/enabled", False),
            # The admin space is how we read back the locators a port-0 listener got.
            ("adminspace/enabled", True),
        ]
        if not self.zenoh_config:
            settings.append(("connect/retry", dict(RECONNECT)))
        if self.lease_ms is not None:
            settings.append(("transport/link/tx/lease", int(self.lease_ms)))
        if self.tls is not None:
            settings += [(f"transport/link/tls/{k}", v) for k, v in self.tls.to_json5().items()]
        if self.access_control is not None:
            settings.append(("access_control", dict(self.access_control)))
        for key, value in settings:
            try:
                c.insert_json5(key, json.dumps(value))
            except Exception as exc:  # zenoh.ZError
                reason = _zenoh_reason(exc)
                raise ConfigError(f"Zenoh refused {key} = {value!r}: {reason}") from None
        return c
