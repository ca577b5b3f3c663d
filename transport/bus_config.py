"""How a process's Zenoh session connects: :class:`BusConfig`, checked before Zenoh sees it.

Modes: ``embedded`` (one process, no network), ``hub`` (a router others connect to), ``client``
(connects to a hub), ``peer`` (a gossip mesh). Endpoints are checked here, so a missing protocol
or an unknown one is one clear error rather than a Zenoh trace.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import zenoh

from transport.errors import ConfigError

__all__ = ["MAX_ENDPOINTS", "PROTOCOLS", "BusConfig", "Mode", "check_endpoint"]

Mode = Literal["embedded", "hub", "client", "peer"]
_ZENOH_MODE = {"embedded": "peer", "hub": "router", "client": "client", "peer": "peer"}
PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
"""Zenoh link protocols an endpoint may name (``tcp/127.0.0.1:7447``)."""
MAX_ENDPOINTS = 64


def check_endpoint(endpoint: str, role: str = "endpoint") -> str:
    """Return ``endpoint`` if it looks like ``PROTOCOL/ADDRESS``, else raise ConfigError.

    Catches the common mistakes before Zenoh does (with a long trace): a missing protocol
    (``127.0.0.1:7447``), an unknown one, an empty address.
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


@dataclass(frozen=True)
class BusConfig:
    """How this process's Zenoh session connects.

    Attributes:
        mode: ``"embedded"`` (peer with no endpoints: one process, no network), ``"hub"``
            (router listening, for clients to connect to), ``"client"`` (connects to a hub),
            ``"peer"`` (gossip mesh: listens and connects to a seed).
        listen: endpoints to listen on, e.g. ``"tcp/127.0.0.1:0"`` (port 0 picks a free port;
            read the real one from :attr:`Bus.locators`).
        connect: endpoints to connect to (a hub, or a mesh seed).
        multicast_scouting: discover sessions by UDP multicast (off: test runs on one machine
            would otherwise discover each other).
        gossip: gossip scouting (needed by a peer mesh).
        lease_ms: link lease; a hung peer is declared dead after about one lease.
    """

    mode: Mode = "embedded"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = False
    lease_ms: int | None = None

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
        tls = [e for e in (*self.listen, *self.connect) if e.startswith(("tls/", "quic/"))]
        if tls:
            raise ConfigError(
                f"{tls[0]!r}: TLS endpoints need certificates, which this bus was not given "
                "(pass --tls DIR; see docs/security.md)"
            )
        if self.mode == "embedded" and (self.listen or self.connect):
            raise ConfigError(
                "an 'embedded' bus has no endpoints (got listen="
                f"{list(self.listen)}, connect={list(self.connect)}); use mode 'hub' or 'peer'"
            )
        if self.mode == "client" and not self.connect:
            raise ConfigError("a 'client' bus needs 'connect' endpoints (got none)")
        if self.lease_ms is not None and self.lease_ms <= 0:
            raise ConfigError(f"'lease_ms' must be a positive int (got {self.lease_ms!r})")

    @classmethod
    def embedded(cls) -> BusConfig:
        return cls(mode="embedded")

    @classmethod
    def hub(cls, listen: Sequence[str] = ("tcp/127.0.0.1:0",), **kw) -> BusConfig:
        return cls(mode="hub", listen=tuple(listen), **kw)

    @classmethod
    def client(cls, connect: Sequence[str], **kw) -> BusConfig:
        return cls(mode="client", connect=tuple(connect), **kw)

    @classmethod
    def peer(
        cls, listen: Sequence[str] = ("tcp/127.0.0.1:0",), connect: Sequence[str] = (), **kw
    ) -> BusConfig:
        kw.setdefault("gossip", True)
        return cls(mode="peer", listen=tuple(listen), connect=tuple(connect), **kw)

    def to_zenoh(self) -> zenoh.Config:
        """The ``zenoh.Config`` for this configuration."""
        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(_ZENOH_MODE[self.mode]))
        c.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        c.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        c.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        c.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip))
        c.insert_json5("scouting/delay", "0")
        c.insert_json5("transport/shared_memory/enabled", "false")
        # The admin space is how we read back the locators a port-0 listener got.
        c.insert_json5("adminspace/enabled", "true")
        if self.lease_ms is not None:
            c.insert_json5("transport/link/tx/lease", str(int(self.lease_ms)))
        return c
