"""Zenoh access control generated from the topic table: each identity may publish and subscribe only its rows.

An *identity* is the common name of the certificate a session presents on a mutually authenticated TLS link
(``vlacell security init`` makes one per name in :data:`~vlacell.contracts.topics.IDENTITIES`). A router (or a
peer) that loads :func:`access_control` filters every message of every link by the remote identity, with
``default_permission: deny``: a message no row allows is dropped where it enters.

For each row ``T`` of the table and each identity ``I``:

- ``I`` in ``T.publishers`` (or ``*``): ``put`` on ``T``'s keys is allowed *into* the router from ``I``;
- ``I`` in ``T.subscribers`` (or ``*``): ``declare_subscriber`` on ``T`` is allowed in from ``I`` and ``put`` on
  ``T`` out to ``I``;
- the recorder subscribes to and receives the whole cell (``vlacell/<cell>/**``);
- every identity learns of every subscription in the cell (``declare_subscriber`` out): a Zenoh session sends a
  publication only where a subscriber is declared, and the recorder's subscription is ``vlacell/<cell>/**``,
  which no narrower rule would let through. A declaration carries a key expression, never data;
- liveliness: ``I`` declares its presence token only under ``@alive/I/``; everyone may watch every token.

Pure functions; the result is the JSON value of Zenoh's ``access_control`` configuration key.
"""

from __future__ import annotations

from typing import Any

from vlacell.contracts.topics import (
    ANYONE,
    IDENTITIES,
    ROOT,
    TOPICS,
    Topic,
    cell_pattern,
    liveliness_pattern,
    validate_cell,
)

#: the identity whose subscription is the whole cell
RECORDER = "recorder"


def _rule(rule_id: str, messages: list[str], flow: str, keys: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": keys}


def _may(names: frozenset[str], identity: str) -> bool:
    return identity in names or ANYONE in names


def rules_of(identity: str, cell: str) -> list[dict[str, Any]]:
    """The allow rules of one identity in ``cell`` (see the module docstring). Raises ``ValueError`` for an
    unknown identity or a bad cell name."""
    if identity not in IDENTITIES:
        raise ValueError(f"unknown identity {identity!r} (known: {sorted(IDENTITIES)})")
    validate_cell(cell)
    everything = cell_pattern(cell)
    alive = [liveliness_pattern(cell)]
    rules = [
        _rule(f"{identity}/see-subscriptions", ["declare_subscriber"], "egress", [everything]),
        _rule(f"{identity}/alive", ["liveliness_token"], "ingress", [f"{ROOT}/{cell}/@alive/{identity}/*"]),
        _rule(
            f"{identity}/watch-alive", ["declare_liveliness_subscriber", "liveliness_query"], "ingress", alive
        ),
        _rule(f"{identity}/see-alive", ["liveliness_token", "reply"], "egress", alive),
    ]
    published = sorted(t.pattern(cell) for t in TOPICS.values() if _may(t.publishers, identity))
    subscribed = sorted(t.pattern(cell) for t in TOPICS.values() if _may(t.subscribers, identity))
    if identity == RECORDER:
        subscribed = [everything]
    if published:
        rules.append(_rule(f"{identity}/publish", ["put"], "ingress", published))
    if subscribed:
        rules.append(_rule(f"{identity}/subscribe", ["declare_subscriber"], "ingress", subscribed))
        rules.append(_rule(f"{identity}/deliver", ["put"], "egress", subscribed))
    return rules


def access_control(cell: str, identities: frozenset[str] = IDENTITIES) -> dict[str, Any]:
    """Zenoh's ``access_control`` value for a router (or peer) of ``cell``: default deny, one subject per
    identity (matched by certificate common name), each identity's :func:`rules_of`."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for identity in sorted(identities):
        own = rules_of(identity, cell)
        rules.extend(own)
        subjects.append({"id": identity, "cert_common_names": [identity]})
        policies.append({"id": identity, "rules": [r["id"] for r in own], "subjects": [identity]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def may_publish(identity: str, topic: Topic[Any]) -> bool:
    """Whether the table lets ``identity`` publish ``topic`` (what the generated rules allow)."""
    return _may(topic.publishers, identity)


def may_subscribe(identity: str, topic: Topic[Any]) -> bool:
    """Whether the table lets ``identity`` subscribe to ``topic`` (the recorder: every topic)."""
    return identity == RECORDER or _may(topic.subscribers, identity)
