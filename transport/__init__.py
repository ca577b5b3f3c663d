"""Transport: the Zenoh bus, message schemas and codecs, fault injection, clocks, keyed RNG.

Imports nothing else of this project. What users touch::

    from transport import Bus, BusConfig, ClockHost, VirtualCoordinator, FaultConfig
"""

from transport.bus import Bus, BusClosed, BusConfig, Reply, WouldBlock
from transport.clock import Clock, ClockHost, Envelope, MissionOver, Participant, WallClock
from transport.codec import Codec, bytes_per_observation, decode, encode
from transport.errors import ClockError, ConfigError, DecodeError, GateTimeout, TransportError
from transport.faults import FaultConfig, FaultInjector, Verdict, parse_fault_args
from transport.messages import (
    FieldQuery,
    FieldReading,
    KnowledgeQuery,
    KnowledgeReply,
    Leg,
    Message,
    MissionEnd,
    Plan,
)
from transport.rng import keyed_rng, keyed_uniform
from transport.vclock import VirtualCoordinator

__all__ = [
    "Bus",
    "BusClosed",
    "BusConfig",
    "Clock",
    "ClockError",
    "ClockHost",
    "Codec",
    "ConfigError",
    "DecodeError",
    "Envelope",
    "FaultConfig",
    "FaultInjector",
    "FieldQuery",
    "FieldReading",
    "GateTimeout",
    "KnowledgeQuery",
    "KnowledgeReply",
    "Leg",
    "Message",
    "MissionEnd",
    "MissionOver",
    "Participant",
    "Plan",
    "Reply",
    "TransportError",
    "Verdict",
    "VirtualCoordinator",
    "WallClock",
    "WouldBlock",
    "bytes_per_observation",
    "decode",
    "encode",
    "keyed_rng",
    "keyed_uniform",
    "parse_fault_args",
]
