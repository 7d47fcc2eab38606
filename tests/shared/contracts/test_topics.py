"""The topic table: one place for key expressions, types and QoS."""

from __future__ import annotations

import re

import pytest
import zenoh

from tests.harness.paths import PRODUCT_FOLDERS, REPO
from vlacell.contracts.messages import registered
from vlacell.contracts.topics import (
    TOPICS,
    Delivery,
    cell_pattern,
    liveliness_key,
    liveliness_pattern,
    topic,
)


def test_every_key_is_a_valid_zenoh_key_expression_under_the_cell() -> None:
    for t in TOPICS.values():
        params = dict.fromkeys(t.placeholders, "top")
        key = t.key("cell1", **params)
        assert key.startswith("vlacell/cell1/")
        zenoh.KeyExpr(key)
        zenoh.KeyExpr(t.pattern("cell1"))
        assert zenoh.KeyExpr(t.pattern("cell1")).intersects(zenoh.KeyExpr(key))
        assert zenoh.KeyExpr(cell_pattern("cell1")).intersects(zenoh.KeyExpr(key))
        assert not zenoh.KeyExpr(cell_pattern("cell2")).intersects(zenoh.KeyExpr(key))


def test_every_message_type_in_the_table_is_registered() -> None:
    schemas = registered()
    for t in TOPICS.values():
        assert schemas[t.message.SCHEMA] is t.message


def test_streams_are_latest_wins_and_commands_lossless() -> None:
    assert topic("camera.frames").qos.delivery is Delivery.LATEST
    assert topic("robot.state").qos.delivery is Delivery.LATEST
    for name in (
        "robot.twist",
        "robot.pose",
        "robot.joint",
        "robot.gripper",
        "policy.actions",
        "episode.events",
    ):
        assert topic(name).qos.delivery is Delivery.LOSSLESS
        assert topic(name).qos.congestion.value == "block"


def test_templated_topics_need_their_placeholders() -> None:
    device = topic("camera.device")
    assert device.placeholders == ("camera",)
    assert device.key("c", camera="top") == "vlacell/c/camera/device/top"
    assert device.pattern("c") == "vlacell/c/camera/device/*"
    with pytest.raises(ValueError, match="needs"):
        device.key("c")
    with pytest.raises(ValueError, match="one chunk"):
        device.key("c", camera="*")
    with pytest.raises(ValueError, match="needs"):
        topic("robot.state").key("c", camera="x")


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a b", "$x", "@x"])
def test_bad_cell_names_are_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="cell name"):
        topic("robot.state").key(bad)


def test_unknown_topic_lists_known_names() -> None:
    with pytest.raises(KeyError, match=r"robot\.state"):
        topic("robot.teleport")


def test_liveliness_keys_are_outside_wildcard_subscriptions() -> None:
    key = liveliness_key("c", "robot", "abc")
    zenoh.KeyExpr(key)
    assert zenoh.KeyExpr(liveliness_pattern("c")).intersects(zenoh.KeyExpr(key))
    # the verbatim @alive chunk keeps tokens out of a recorder's vlacell/<cell>/** subscription
    assert not zenoh.KeyExpr(cell_pattern("c")).intersects(zenoh.KeyExpr(key))


def test_no_code_outside_the_table_writes_key_expressions() -> None:
    pattern = re.compile(r"""["']vlacell/""")
    offenders = [
        str(path.relative_to(REPO))
        for folder in PRODUCT_FOLDERS
        for path in (REPO / folder).rglob("*.py")
        if path.name != "topics.py" and pattern.search(path.read_text())
    ]
    assert offenders == []
