"""The lockstep runner and `telesocial collect`: channels, episodes, determinism."""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from evaluation.collect import collect
from evaluation.lockstep import LockstepRunner
from schemas.mcap_io import read_messages, summarize
from schemas.messages import Tracks
from schemas.topics import TOPICS

ROOT = Path(__file__).resolve().parents[1]
PER_STEP = (
    "clock",
    "sim/truth",
    "sensors/laser",
    "sensors/rgbd",
    "base/odom",
    "pilot/cmd_vel",
    "perception/tracks",
    "base/cmd_vel",
    # A state, republished every tick: the standing choice where the person is now.
    "pilot/target",
)


def raw_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [
            (channel.topic, message.log_time, bytes(message.data))
            for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True)
        ]


def test_collect_writes_every_live_channel_once_per_step(tmp_path: Path) -> None:
    out = tmp_path / "group.mcap"
    steps = 250
    summary = collect("group", steps, seed=1, out=out, progress=False)
    assert summary.steps == steps
    info = summarize(out)
    counts = {t["topic"]: t["count"] for t in info["topics"].values()}
    schemas = {t["topic"]: t["schema"] for t in info["topics"].values()}
    for topic in PER_STEP:
        assert counts[topic] == steps, topic
    assert counts["trial/event"] >= 2
    # Exactly the types a live recording has, channel by channel.
    for topic, schema in schemas.items():
        assert schema == TOPICS[topic].type.schema_name
    assert not set(counts) - set(PER_STEP) - {"pilot/target", "trial/event"}


def test_same_seed_same_messages_other_seed_other_messages(tmp_path: Path) -> None:
    a, b, c = (tmp_path / f"{name}.mcap" for name in "abc")
    for path, seed in ((a, 7), (b, 7), (c, 8)):
        collect("follow", 200, seed=seed, out=path, progress=False)
    assert raw_messages(a) == raw_messages(b)
    assert raw_messages(a) != raw_messages(c)


def test_episodes_are_framed_by_events_and_time_runs_on(tmp_path: Path) -> None:
    out = tmp_path / "approach.mcap"
    collect("approach", 1500, seed=2, out=out, progress=False)
    events = [m.message for m in read_messages(out, ["trial/event"])]
    kinds = [e.kind for e in events]
    assert kinds[0] == "episode_start" and kinds[-1] == "episode_end"
    assert kinds.count("episode_start") == kinds.count("episode_end")
    stamps = [m.log_time for m in read_messages(out, ["sim/truth"])]
    assert all(b > a for a, b in itertools.pairwise(stamps))


class ConstantPolicy:
    name = "constant"
    artifact = "test"

    def __init__(self) -> None:
        self.seen = 0

    def reset(self) -> None:
        self.seen = 0

    def act(self, tracks: Tracks) -> tuple[float, float]:
        self.seen += 1
        return 0.1, 0.2


def test_a_policy_drives_and_the_pilot_still_labels() -> None:
    policy = ConstantPolicy()
    runner = LockstepRunner("group", seed=3, policy=policy)
    runner.run(50)
    assert policy.seen == 50
    assert runner.summary.messages["policy/cmd_vel"] == 50
    assert runner.summary.messages["pilot/cmd_vel"] == 50
    # After the acceleration ramp the base executes the policy's command.
    robot = runner.sim.world.state.robot
    assert abs(robot.v - 0.1) < 1e-6 and abs(robot.omega - 0.2) < 1e-6


def test_collect_command_line(tmp_path: Path) -> None:
    out = tmp_path / "f.mcap"
    result = subprocess.run(
        [sys.executable, "-m", "telesocial.cli", "collect", "--task", "follow"]
        + ["--steps", "120", "--seed", "4", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert result.returncode == 0, result.stderr
    assert "120 steps" in result.stdout
    meta = {m["name"]: m["data"] for m in summarize(out)["metadata"]}
    assert meta["telesocial"]["task"] == "follow"
    bad = subprocess.run(
        [sys.executable, "-m", "telesocial.cli", "collect", "--task", "follow", "--steps", "0"]
        + ["--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert bad.returncode == 2
