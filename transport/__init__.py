"""Transport: the Zenoh bus, message schemas and codecs, fault injection, clocks, keyed RNG, and
the pure geometry every layer shares.

Imports nothing else of this project. What users touch::

    from transport import Bus, BusConfig, ClockHost, VirtualCoordinator, FaultConfig

Names are loaded on first use (PEP 562), so that importing a pure module (``transport.geometry``,
``transport.rng``, ``transport.messages``) never imports Zenoh or asyncio: the robot's brain
imports those modules and must stay free of I/O.
"""

from __future__ import annotations

from transport.lazy import lazy_exports as _lazy_exports

_EXPORTS: dict[str, str] = {
    "Arena": "transport.geometry",
    "Bus": "transport.bus",
    "BusClosed": "transport.errors",
    "BusConfig": "transport.bus_config",
    "BusError": "transport.errors",
    "Clock": "transport.clock",
    "ClockError": "transport.errors",
    "ClockHost": "transport.clock_host",
    "Codec": "transport.codec",
    "ConfigError": "transport.errors",
    "Counted": "transport.framing",
    "DecodeError": "transport.errors",
    "Envelope": "transport.framing",
    "FaultConfig": "transport.faults",
    "FaultInjector": "transport.faults",
    "FieldQuery": "transport.messages",
    "FieldReading": "transport.messages",
    "GateTimeout": "transport.errors",
    "HubUnreachable": "transport.errors",
    "Presence": "transport.presence",
    "StartBarrier": "transport.barrier",
    "StreamStore": "transport.store",
    "KnowledgeQuery": "transport.messages",
    "KnowledgeReply": "transport.messages",
    "Leg": "transport.messages",
    "Message": "transport.messages",
    "MissionEnd": "transport.messages",
    "MissionObserver": "transport.observe",
    "MissionOver": "transport.errors",
    "Participant": "transport.clock",
    "Plan": "transport.messages",
    "Reply": "transport.bus",
    "Segment": "transport.geometry",
    "Track": "transport.geometry",
    "TransportError": "transport.errors",
    "Verdict": "transport.faults",
    "VirtualCoordinator": "transport.vclock",
    "WallClock": "transport.clock",
    "WouldBlock": "transport.errors",
    "bytes_per_observation": "transport.codec",
    "decode": "transport.codec",
    "encode": "transport.codec",
    "keyed_rng": "transport.rng",
    "keyed_uniform": "transport.rng",
    "parse_fault_args": "transport.faults",
    "read_counted": "transport.framing",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS, globals())
