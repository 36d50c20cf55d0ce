"""The replay library and CLI: selection, pacing, pause/resume/seek/speed, loops, bad records.

Pacing is judged on the real clock with a publish that only notes the time:
each message must leave near its due time (absolute schedule), and a slow
publish must not push the ones after it late. The figures (|actual - due|
p50/p99 at 1x and 10x, over Zenoh) are bench/replay_pacing.py's.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from schemas.mcap_io import McapWriter
from schemas.messages import Header, Message, Odometry, Twist
from telesocial.cli import main
from telesocial.node import Node
from telesocial.replay import Player, ReplayError, select
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import LOADED, wait_for

pytestmark = pytest.mark.timeout(60)


def make_recording(path: Path, seconds: float = 2.0, rate: float = 20.0, bad: int = 0) -> Path:
    """Odometry and pilot commands at `rate` from log time 100 s, plus `bad` broken records."""
    with McapWriter(path, robot="rec") as writer:
        n = round(seconds * rate)
        for i in range(n):
            t = 100.0 + i / rate
            writer.write("base/odom", Odometry(header=Header(stamp=t, seq=i), x=i, y=0, theta=0))
            command = Twist(header=Header(stamp=t, seq=i), v=0.1, omega=0.0, source="t")
            writer.write("pilot/cmd_vel", command)
        for i in range(bad):
            writer.write_raw(
                "base/odom",
                "telesocial.Odometry",
                b'{"header": {"stamp": "x"}}',
                log_time_ns=int((100.0 + i / rate) * 1e9) + 1,
                publish_time_ns=0,
                sequence=10_000 + i,
            )
        writer.write_raw(
            "recorder/drops", "", b"{}", log_time_ns=int(100e9), publish_time_ns=0, sequence=0
        )
    return path


class Sink:
    def __init__(self, delay: float = 0.0) -> None:
        self.got: list[tuple[float, str, Message]] = []
        self.delay = delay

    def __call__(self, topic: str, message: Message) -> None:
        self.got.append((time.monotonic(), topic, message))
        if self.delay:
            time.sleep(self.delay)


def test_select_by_pattern_and_what_is_left_out(tmp_path: Path) -> None:
    path = make_recording(tmp_path / "r.mcap")
    every = select(path, commands=True)
    assert every.robot == "rec" and every.topics == ("base/odom", "pilot/cmd_vel")
    assert every.skipped == {"recorder/drops": "not a table topic"}
    # A command (the recorded teleop) only when asked for, and said why.
    safe = select(path)
    assert safe.topics == ("base/odom",)
    assert safe.skipped["pilot/cmd_vel"] == "a command: --commands plays it"
    assert select(path, ["pilot/*"], commands=True).topics == ("pilot/cmd_vel",)
    with pytest.raises(ReplayError, match="nothing to replay"):
        select(path, ["pilot/*"])
    assert every.first == 100.0 and every.last == pytest.approx(101.95)
    assert select(path, ["base/*"]).topics == ("base/odom",)
    assert select(path, exclude=["pilot/*"]).topics == ("base/odom",)
    with pytest.raises(ReplayError, match="nothing to replay"):
        select(path, ["sensors/*"])
    with pytest.raises(ReplayError, match="no robot 'other'"):
        select(path, robot="other")


def test_pace_is_absolute_and_a_slow_put_does_not_shift_the_rest(tmp_path: Path) -> None:
    path = make_recording(tmp_path / "r.mcap", seconds=1.0, rate=50.0)
    sink = Sink(delay=0.004)  # two puts per 20 ms tick: 8 of its 20 ms are spent putting
    player = Player(
        path, select(path, ["base/odom", "pilot/cmd_vel"], commands=True), sink, speed=1.0
    )
    began = time.monotonic()
    status = player.run()
    took = time.monotonic() - began
    assert status["sent"] == 100 and status["finished"]
    # Per-message sleeping would take 1 s + 100 x 4 ms; the absolute schedule ~1 s.
    assert took < 0.98 + 0.2 * LOADED, took
    first = sink.got[0][0]
    odom = [(t - first, m.header.stamp - 100.0) for t, topic, m in sink.got if topic == "base/odom"]
    worst = max(abs(sent - due) for sent, due in odom)
    assert worst < 0.015 * LOADED, worst
    p50 = status["lateness_p50"] * 1e3
    print(f"\n1x, 4 ms puts: p50 {p50:.2f} ms, worst odom {worst * 1e3:.2f} ms")


def test_speed_start_end_and_loop(tmp_path: Path) -> None:
    path = make_recording(tmp_path / "r.mcap", seconds=2.0, rate=20.0)
    selection = select(path, ["base/odom"])
    sink = Sink()
    status = Player(path, selection, sink, speed=10.0, start=0.5, end=1.5).run()
    stamps = [m.header.stamp for _, _, m in sink.got]
    assert stamps[0] == 100.5 and stamps[-1] == pytest.approx(101.45) and len(stamps) == 20
    assert sink.got[-1][0] - sink.got[0][0] == pytest.approx(0.095, abs=0.03 * LOADED)
    assert status["passes"] == 1
    looped = Sink()
    player = Player(path, selection, looped, speed=20.0, loop=True)
    thread = threading.Thread(target=player.run)
    thread.start()
    assert wait_for(lambda: player.passes >= 2, 5 * LOADED)
    player.stop()
    thread.join(2)
    assert not thread.is_alive() and len(looped.got) >= 80
    with pytest.raises(ReplayError, match="speed"):
        Player(path, selection, sink, speed=0.0)
    with pytest.raises(ReplayError, match="start"):
        Player(path, selection, sink, start=1.0, end=0.5)


def test_pause_resume_seek_and_speed_by_control(tmp_path: Path) -> None:
    path = make_recording(tmp_path / "r.mcap", seconds=2.0, rate=20.0)
    sink = Sink()
    player = Player(path, select(path, ["base/odom"]), sink, speed=1.0)
    thread = threading.Thread(target=player.run)
    thread.start()
    try:
        assert wait_for(lambda: len(sink.got) >= 3, 2 * LOADED)
        assert player.control({"op": "pause"})["paused"]
        held = len(sink.got)
        time.sleep(0.3)
        assert len(sink.got) <= held + 1  # one may have been on its way
        before = len(sink.got)
        player.control({"op": "seek", "to": 1.5})
        resumed = player.control({"op": "resume"})
        assert not resumed["paused"]
        assert wait_for(lambda: len(sink.got) > before, 1 * LOADED)
        # No burst on resume: the schedule starts again at the next message.
        after = [m.header.stamp for _, _, m in sink.got[before:]]
        assert after[0] == 101.5, after[:3]
        assert player.control({"op": "speed", "speed": 5})["speed"] == 5
        with pytest.raises(ReplayError, match="unknown op"):
            player.control({"op": "rewind"})
        with pytest.raises(ReplayError, match="seek to 99"):
            player.control({"op": "seek", "to": 99})
        thread.join(3 * LOADED)
        assert player.finished and player.status()["position"] == pytest.approx(1.95)
    finally:
        player.stop()
        thread.join(2)


def test_bad_records_are_skipped_and_counted(tmp_path: Path) -> None:
    path = make_recording(tmp_path / "r.mcap", seconds=0.5, rate=20.0, bad=3)
    sink = Sink()
    status = Player(path, select(path, commands=True), sink, speed=50.0).run()
    assert status["sent"] == 20 and status["skipped"] == 3
    assert status["skipped_by_topic"] == {"base/odom": 3}


def test_cli_replays_onto_a_new_robot_prefix(
    tmp_path: Path, router: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = make_recording(tmp_path / "r.mcap", seconds=0.5, rate=20.0, bad=2)
    args = ZenohArgs(mode="client", connect=[router], robot="live")
    with Node("probe", args, handle_signals=False, announce=False, open_timeout=5) as node:
        odom = node.subscribe("base/odom", capacity=64)
        time.sleep(0.3)
        code = main(
            ["replay", str(path), "--topics", "base/odom", "--robot", "live"]
            + ["--connect", router, "--speed", "5", "--json"]
        )
        assert code == 0
        assert wait_for(lambda: odom.stats()["received"] >= 10, 3)
    out, err = capsys.readouterr()
    assert '"sent": 10' in out and "skipped 2 undecodable records (base/odom 2)" in err
    assert "not playing pilot/cmd_vel (not selected)" in err
    assert main(["replay", str(tmp_path / "none.mcap"), "--connect", router]) == 1
