"""The topic table against DESIGN.md: keys, types, QoS, robot prefixes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import zenoh

from schemas import topics as t
from schemas.messages import (
    MESSAGE_TYPES,
    Clock,
    Detections,
    EStop,
    Feedback,
    Message,
    Odometry,
    PolicyInput,
    PolicyStatus,
    SafetyStatus,
    SimTruth,
    TargetSelection,
    Tracks,
    TrialEvent,
    Twist,
)

#: DESIGN.md, section Topics: key (after `<robot>/`) -> type.
DESIGN_TOPICS: dict[str, type[Message]] = {
    "sensors/laser": Detections,
    "sensors/rgbd": Detections,
    "base/odom": Odometry,
    "pilot/cmd_vel": Twist,
    "pilot/target": TargetSelection,
    "perception/tracks": Tracks,
    "policy/cmd_vel": Twist,
    "policy/shadow/cmd_vel": Twist,
    "policy/status": PolicyStatus,
    "policy/input": PolicyInput,
    "safety/estop": EStop,
    "base/cmd_vel": Twist,
    "safety/status": SafetyStatus,
    "trial/event": TrialEvent,
    "trial/feedback": Feedback,
    "sim/truth": SimTruth,
    "clock": Clock,
}
#: DESIGN.md: the topics that carry state rather than a stream.
DESIGN_STATE = {"pilot/target", "policy/status", "safety/status", "clock"}
DESIGN_QUERYABLES = {
    "policy/control",
    "recorder/control",
    "safety/control",
    "sim/control",
    "replay/control",
}
#: DESIGN.md: "commands (`*/cmd_vel`, `safety/estop`) at priority REAL_TIME with express".
COMMAND_PATTERNS = ("robot/*/cmd_vel", "robot/safety/estop")

#: The repository's own copy: the design a user of the repo reads, checked on every clone.
DESIGN_MD = Path(__file__).resolve().parents[1] / "docs" / "DESIGN.md"
ROW = re.compile(
    r"^\| `(?P<key>[^`]+)` \| (?P<type>\w+) \| (?P<kind>\w+) \| (?P<qos>\w+) \| (?P<rate>[^|]+) \|",
    flags=re.MULTILINE,
)


def design_rows(text: str) -> dict[str, dict[str, str]]:
    """DESIGN.md's topic table: key -> its type, kind, qos and rate cells."""
    section = text.split("## Topics", 1)[1].split("\n## ", 1)[0]
    return {
        m["key"]: {"type": m["type"], "kind": m["kind"], "qos": m["qos"], "rate": m["rate"].strip()}
        for m in ROW.finditer(section)
    }


def _keyexpr_ok(key: str) -> bool:
    """A concrete Zenoh key: parses, is already canonical, and has no wildcard."""
    try:
        parsed = zenoh.KeyExpr(key)
    except zenoh.ZError:
        return False
    return str(parsed) == key and "*" not in key and "$" not in key


def test_table_has_exactly_the_design_topics_with_their_types() -> None:
    assert {name: topic.type for name, topic in t.TOPICS.items()} == DESIGN_TOPICS


def test_design_md_topics_table_matches_the_code() -> None:
    """Every row of DESIGN.md's table (type, kind, QoS class, rate) is the code's, and
    DESIGN_TOPICS above is the table's."""
    text = DESIGN_MD.read_text()
    rows = design_rows(text)
    assert {key: f"telesocial.{row['type']}" for key, row in rows.items()} == {
        key: kind.schema_name for key, kind in DESIGN_TOPICS.items()
    }
    assert {key for key, row in rows.items() if row["kind"] == "state"} == DESIGN_STATE
    classes = {id(qos): name for name, qos in t.QOS_CLASSES.items()}
    for key, row in rows.items():
        topic = t.TOPICS[key]
        assert row["kind"] == topic.kind, key
        assert row["qos"] == classes[id(topic.qos)], key
        assert row["rate"] == topic.rate, key
    section = text.split("## Topics", 1)[1].split("\n## ", 1)[0]
    queryables = re.search(r"Queryables[^:]*:(.*?)\.\s", section, flags=re.DOTALL)
    assert queryables is not None
    assert set(re.findall(r"`([^`]+)`", queryables.group(1))) == DESIGN_QUERYABLES


def test_the_design_check_sees_a_changed_cell() -> None:
    text = DESIGN_MD.read_text()
    row = "| `base/cmd_vel` | Twist | stream | command | "
    row += "20 Hz + on each fresh command, never silent |"
    assert row in text
    changed = design_rows(text.replace(row, row.replace("command", "sensor")))
    assert changed["base/cmd_vel"]["qos"] == "sensor"
    assert design_rows(text)["base/cmd_vel"]["qos"] == "command"


def test_state_topics_are_the_designs() -> None:
    assert set(t.state_topics()) == DESIGN_STATE
    assert all(t.TOPICS[name].kind == "stream" for name in set(t.TOPICS) - DESIGN_STATE)


def test_every_entry_is_consistent() -> None:
    for name, topic in t.TOPICS.items():
        assert topic.name == name
        assert topic.type in MESSAGE_TYPES.values()
        assert topic.rate and topic.doc
        assert t.topic(name) is topic


@pytest.mark.parametrize("name", [*t.TOPICS, *t.QUERYABLES])
def test_every_key_is_a_valid_relative_zenoh_key(name: str) -> None:
    assert _keyexpr_ok(name), name
    assert not name.startswith(t.ALIVE + "/")  # liveliness lives apart from data
    full = t.key("robot", name)
    assert _keyexpr_ok(full)
    assert t.relative("robot", full) == name


def test_queryables_and_liveliness_match_the_design() -> None:
    assert set(t.QUERYABLES) == DESIGN_QUERYABLES
    assert not set(t.QUERYABLES) & set(t.TOPICS)
    assert _keyexpr_ok(t.key("robot", f"{t.ALIVE}/policy"))
    assert _keyexpr_ok(t.key("robot", t.NODE_STATS.format(service="policy")))


def _is_command(name: str) -> bool:
    key = zenoh.KeyExpr(t.key("robot", name))
    return any(zenoh.KeyExpr(pattern).includes(key) for pattern in COMMAND_PATTERNS)


def test_command_topics_are_real_time_and_express() -> None:
    commands = {name for name in t.TOPICS if _is_command(name)}
    # `*` is one key chunk: the shadow policy's command is monitored, never executed.
    assert commands == {"pilot/cmd_vel", "policy/cmd_vel", "base/cmd_vel", "safety/estop"}
    for name in commands:
        qos = t.TOPICS[name].qos
        assert qos.priority == "real_time", name
        assert qos.express, name
        assert qos.block_when_congested, name  # a lost stop is worse than a late one


def test_only_commands_are_real_time_and_bulk_topics_drop() -> None:
    for name, topic in t.TOPICS.items():
        if _is_command(name):
            continue
        assert topic.qos.priority != "real_time", name
        assert not topic.qos.block_when_congested, name
    for name in ("sensors/laser", "sensors/rgbd", "perception/tracks", "sim/truth"):
        assert t.TOPICS[name].qos.priority in ("data", "background")


def test_robot_prefix() -> None:
    assert t.key("robot", "base/odom") == "robot/base/odom"
    assert t.key("r2", "base/odom") == "r2/base/odom"
    assert t.relative("robot", "robot/base/odom") == "base/odom"
    assert t.relative("robot", "r2/base/odom") is None
    assert t.relative("robot", "robotx/base/odom") is None
    assert t.validate_robot("r2-d2") == "r2-d2"
    for bad in ("", "a/b", "a*", "$x", "a?", "a#", " a", "a "):
        with pytest.raises(ValueError):
            t.validate_robot(bad)
    # A ROS 2 domain's keys start with its id, its graph's with `@ros2_lv`.
    for ros in ("0", "42", "@ros2_lv", "@x"):
        with pytest.raises(ValueError, match="collides with ROS 2 keys"):
            t.validate_robot(ros)
    assert t.validate_robot("robot0") == "robot0"


def test_default_robot_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(t.ROBOT_ENV, raising=False)
    assert t.default_robot() == t.DEFAULT_ROBOT == "robot"
    monkeypatch.setenv(t.ROBOT_ENV, "r7")
    assert t.default_robot() == "r7"


def test_unknown_topic_lists_the_known_ones() -> None:
    with pytest.raises(KeyError, match="perception/tracks"):
        t.topic("perception/track")
