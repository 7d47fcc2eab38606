"""The access control generated from the topic table: each identity may publish and subscribe its rows only."""

from __future__ import annotations

import json

import pytest
import zenoh

from vlacell.contracts.topics import ANYONE, IDENTITIES, TOPICS, cell_pattern
from vlacell.core.acl import access_control, may_publish, may_subscribe, rules_of


def _keys(identity: str, rule: str) -> set[str]:
    by_id = {r["id"]: r for r in rules_of(identity, "c1")}
    return set(by_id[f"{identity}/{rule}"]["key_exprs"]) if f"{identity}/{rule}" in by_id else set()


@pytest.mark.parametrize(
    ("identity", "topic", "publish", "subscribe"),
    [
        ("policy", "policy.actions", True, False),
        ("policy", "robot.state", False, True),
        ("camera", "robot.twist", False, False),
        ("camera", "robot.estop", True, False),  # anyone may stop the arm
        ("camera", "camera.frames", True, False),
        ("console", "robot.twist", True, False),
        ("robot", "robot.twist", False, True),
        ("robot", "policy.actions", False, True),
        ("robot", "robot.state", True, False),
        ("recorder", "episode.events", True, True),
        ("recorder", "policy.observations", False, True),  # the recorder records the whole cell
        ("teleop", "robot.joint", True, False),
        ("eval", "sim.task", False, True),
        ("eval", "robot.state", False, True),  # how near a policy came to the cube
        ("replay", "camera.frames", True, False),
    ],
)
def test_rules_follow_the_table(identity: str, topic: str, publish: bool, subscribe: bool) -> None:
    t = TOPICS[topic]
    assert (t.pattern("c1") in _keys(identity, "publish")) is publish
    subscribed = _keys(identity, "subscribe")
    assert (t.pattern("c1") in subscribed or cell_pattern("c1") in subscribed) is subscribe
    assert may_publish(identity, t) is publish and may_subscribe(identity, t) is subscribe
    assert _keys(identity, "deliver") == subscribed, "what it may subscribe to is what it is sent"


def test_every_identity_announces_only_its_own_presence_and_may_see_every_subscription() -> None:
    for identity in IDENTITIES:
        assert _keys(identity, "alive") == {f"vlacell/c1/@alive/{identity}/*"}
        assert _keys(identity, "see-subscriptions") == {"vlacell/c1/**"}
        rules = rules_of(identity, "c1")
        assert all(r["permission"] == "allow" and len(r["flows"]) == 1 for r in rules)
        flows = {r["id"].split("/", 1)[1]: r["flows"][0] for r in rules}
        assert flows.get("publish", "ingress") == "ingress" and flows.get("deliver", "egress") == "egress"


def test_the_whole_document_is_default_deny_and_zenoh_accepts_it() -> None:
    acl = access_control("c1")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {s["id"] for s in acl["subjects"]} == IDENTITIES
    assert all(s["cert_common_names"] == [s["id"]] for s in acl["subjects"])
    rule_ids = [r["id"] for r in acl["rules"]]
    assert len(rule_ids) == len(set(rule_ids))
    assert {rid for p in acl["policies"] for rid in p["rules"]} == set(rule_ids)
    config = zenoh.Config()
    config.insert_json5("access_control", json.dumps(acl))  # Zenoh's own schema check
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"


def test_every_publisher_of_the_table_has_a_rule_and_nobody_else_does() -> None:
    publishers: dict[str, set[str]] = {}
    for identity in IDENTITIES:
        publishers[identity] = _keys(identity, "publish")
    for t in TOPICS.values():
        allowed = {i for i in IDENTITIES if t.pattern("c1") in publishers[i]}
        expected = set(IDENTITIES) if ANYONE in t.publishers else set(t.publishers)
        assert allowed == expected, t.name


@pytest.mark.parametrize(("identity", "cell", "error"), [("intruder", "c1", "unknown identity"),
                                                          ("robot", "a/b", "cell name")])  # fmt: skip
def test_bad_arguments_are_refused(identity: str, cell: str, error: str) -> None:
    with pytest.raises(ValueError, match=error):
        rules_of(identity, cell)
