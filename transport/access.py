"""Who may say what on a hub: Zenoh access control built from the mission's roles.

The hub (a Zenoh router) checks every message that crosses it against rules bound to the
common name of the sender's TLS certificate. Default: deny. Each role is granted exactly the
key expressions its code declares (a subscription wider than its rule would get nothing), under
any run id (``swarm/*/...``)::

    role        publishes / serves                        subscribes / asks / watches
    sim         sim/end/sim, sim/field (queryable),        sim/leg/*, clock/rep/**, its own
                clock/ctl/**, clock/end, clock/coord,      clock/ctl/sim/*, clock/ctl/all,
                ctl/shutdown, alive/sim, clock/rep/sim/*   clock/end, robot/*/knowledge|report,
                                                           alive/*, clock/coord
    agents-k    radio/<r>, sim/leg/<r>, alive/<r>,         radio/*, sim/end/*, sim/field,
                robot/<r>/knowledge|report (queryables),   clock/ctl/agents-k/*, clock/ctl/all,
                clock/rep/agents-k/*   (r: its robots)     clock/end, ctl/shutdown, clock/coord,
                                                           alive/*
    viewer      nothing                                    radio/*, sim/leg/*, sim/end/*, alive/*

Anything else is dropped silently by the hub. ``docs/security.md`` has the threat model. The
rules only act at the hub, on its remote sessions: the hub's own session (``swarm run
--processes``, whose hub is the runner) is not filtered.

Zenoh's message kinds (measured on eclipse-zenoh 1.10): a publisher needs ``put`` ingress, and a
declared publisher also ``declare_subscriber`` egress on the subscriptions it feeds (it learns of
them to filter on the writer's side: without it, it never sends); a subscriber
``declare_subscriber`` ingress and ``put`` egress; a querier ``query`` ingress and ``reply``
egress; a queryable ``declare_queryable`` ingress, ``query`` egress and ``reply`` ingress; a
liveliness token ``liveliness_token`` ingress; a liveliness watcher ``liveliness_token`` egress,
``declare_liveliness_subscriber`` and ``liveliness_query`` ingress.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from transport import keys

__all__ = ["ANY_RUN", "access_control", "role_grants"]

ANY_RUN = "swarm/*"
"""The key prefix rules use: every run id (one key chunk)."""

_PUBLISH = (("put",), ("ingress",))
_SEE_SUBSCRIBERS = (("declare_subscriber",), ("egress",))
_SUBSCRIBE = [(("declare_subscriber",), ("ingress",)), (("put",), ("egress",))]
_ASK = [(("query",), ("ingress",)), (("reply",), ("egress",))]
_SERVE = [(("declare_queryable", "reply"), ("ingress",)), (("query",), ("egress",))]
_TOKEN = (("liveliness_token",), ("ingress",))
_WATCH = [
    (("liveliness_token",), ("egress",)),
    (("declare_liveliness_subscriber", "liveliness_query"), ("ingress",)),
]

Grant = tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]
"""``(messages, flows, key_exprs)``: one allow rule."""


def _k(*chunks: str) -> str:
    return "/".join([ANY_RUN, *chunks])


def _grants(pairs: Iterable[tuple[tuple[str, ...], tuple[str, ...]]], ks: Sequence[str]):
    return [(m, f, tuple(ks)) for m, f in pairs]


def role_grants(kind: str, name: str, robots: Sequence[int] = ()) -> list[Grant]:
    """The allow rules of one role.

    Args:
        kind: ``"sim"``, ``"agents"`` or ``"viewer"``.
        name: the role's name (its certificate's common name): the clock identity of an
            agents host (``agents-0``) or of the simulator (``sim``).
        robots: the robot ids an agents host may speak for.

    Returns:
        ``[(messages, flows, key_exprs), ...]``.

    Raises:
        ValueError: an unknown kind, a bad name, or an agents role without robots.
    """
    keys.validate_chunk(name, "role name")
    radio, leg, end = keys.RADIO_STREAM, keys.LEG_STREAM, keys.END_STREAM
    watch = _grants(_WATCH, [_k("alive", "*")])
    if kind == "viewer":
        return _grants(_SUBSCRIBE, [_k(radio, "*"), _k(leg, "*"), _k(end, "*")]) + watch
    clock_in = [_k("clock", "ctl", name, "*"), _k("clock", "ctl", "all"), _k("clock", "end")]
    own_rep = _k("clock", "rep", name, "*")
    coord = _grants(_WATCH, [_k("clock", "coord")])
    if kind == "sim":
        sim = keys.participant_name(keys.SIM_ID)
        publish = [_k(end, sim), _k("clock", "ctl", "**"), _k("clock", "end"), own_rep]
        publish.append(_k("ctl", "shutdown"))
        subscribe = [_k(leg, "*"), _k("clock", "rep", "**"), *clock_in]
        audience = [
            _k(end, "*"),
            _k("clock", "ctl", "**"),
            _k("clock", "end"),
            _k("ctl", "shutdown"),
        ]
        return [
            (*_PUBLISH, tuple(publish)),
            (*_SEE_SUBSCRIBERS, (*audience, _k("clock", "rep", "**"))),
            *_grants(_SUBSCRIBE, subscribe),
            *_grants(_SERVE, [_k("sim", "field")]),
            *_grants(_ASK, [_k("robot", "*", "knowledge"), _k("robot", "*", "report")]),
            (*_TOKEN, (_k("alive", sim), _k("clock", "coord"))),
            *watch,
            *coord,
        ]
    if kind == "agents":
        ids = sorted({int(r) for r in robots})
        if not ids:
            raise ValueError(f"agents role {name!r} has no robots")
        own = [keys.participant_name(r) for r in ids]
        publish = [_k(radio, r) for r in own] + [_k(leg, r) for r in own] + [own_rep]
        subscribe = [_k(radio, "*"), _k(end, "*"), *clock_in, _k("ctl", "shutdown")]
        return [
            (*_PUBLISH, tuple(publish)),
            (*_SEE_SUBSCRIBERS, (_k(radio, "*"), _k(leg, "*"), _k("clock", "rep", "**"))),
            *_grants(_SUBSCRIBE, subscribe),
            *_grants(_ASK, [_k("sim", "field")]),
            *_grants(_SERVE, [_k("robot", r, "*") for r in own]),
            (*_TOKEN, tuple(_k("alive", r) for r in own)),
            *watch,
            *coord,
        ]
    raise ValueError(f"unknown role kind {kind!r} (expected sim, agents or viewer)")


def access_control(
    agents: Mapping[str, Sequence[int]],
    *,
    sim: Sequence[str] = ("sim",),
    viewers: Sequence[str] = (),
) -> dict[str, Any]:
    """Zenoh's ``access_control`` table for a hub: default deny, each role its own grants.

    Args:
        agents: agents role name (certificate common name) -> the robot ids it hosts. Two roles
            may not share a robot.
        sim: the simulator/coordinator role names.
        viewers: read-only role names.

    Returns:
        The table, ready for ``BusConfig(access_control=...)``.

    Raises:
        ValueError: a role named twice, a robot in two agents roles, a bad name.
    """
    roles: list[tuple[str, str, Sequence[int]]] = [("sim", n, ()) for n in sim]
    roles += [("agents", n, ids) for n, ids in agents.items()]
    roles += [("viewer", n, ()) for n in viewers]
    names = [n for _, n, _ in roles]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"roles named more than once: {twice}")
    owner: dict[int, str] = {}
    for _, n, ids in roles:
        for r in ids:
            if int(r) in owner:
                raise ValueError(f"robot {r} belongs to both {owner[int(r)]!r} and {n!r}")
            owner[int(r)] = n
    rules, subjects, policies = [], [], []
    for kind, name, ids in roles:
        rule_ids = []
        for i, (messages, flows, key_exprs) in enumerate(role_grants(kind, name, ids)):
            rid = f"{name}-{i}"
            rules.append(
                {
                    "id": rid,
                    "permission": "allow",
                    "messages": list(messages),
                    "flows": list(flows),
                    "key_exprs": list(key_exprs),
                }
            )
            rule_ids.append(rid)
        subjects.append({"id": f"cn-{name}", "cert_common_names": [name]})
        policies.append({"id": f"policy-{name}", "rules": rule_ids, "subjects": [f"cn-{name}"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
