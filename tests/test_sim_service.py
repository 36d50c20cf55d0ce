"""The live sim: LiveSim's logic, and the service over a real router matching the lockstep run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import msgspec
import pytest

from schemas.messages import Header, SimTruth, Twist
from services.sim.live import LiveConfig, LiveSim
from services.sim.stepper import SimStepper
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import wait_for

ROOT = Path(__file__).resolve().parents[1]


def topics(out: list) -> list[str]:
    return [name for name, _ in out]


def test_tick_publishes_the_clock_then_sensors_truth_and_pilot() -> None:
    live = LiveSim(LiveConfig(task="group", seed=1))
    first = live.tick()
    assert topics(first)[:2] == ["clock", "trial/event"]  # the time, then episode_start
    names = topics(first)
    for name in ("sim/truth", "sensors/laser", "sensors/rgbd", "base/odom", "pilot/cmd_vel"):
        assert name in names
    stamps = {m.header.stamp for _, m in first if m.header.stamp is not None}
    assert stamps == {0.0}  # one time base: the clock is the messages' stamp
    choice = dict(first)["pilot/target"]
    assert choice.chosen_at == 0.0 and choice.x is not None
    # A state: the same choice every tick, where the person is now, for late joiners.
    refresh = dict(live.tick())["pilot/target"]
    assert refresh.chosen_at == 0.0 and refresh.header.stamp == pytest.approx(0.1)
    assert dict(live.tick())["clock"].header.stamp == pytest.approx(0.2)


def test_pilot_target_only_sends_the_target_but_no_commands() -> None:
    live = LiveSim(LiveConfig(task="group", seed=1, pilot_commands=False))
    names = topics(live.tick())
    assert "pilot/target" in names and "pilot/cmd_vel" not in names
    assert live.status()["pilot_commands"] is False
    # Handing control back to the pilot is a control request away.
    assert live.control({"op": "pilot", "commands": True})["pilot_commands"] is True
    assert "pilot/cmd_vel" in topics(live.tick())
    with pytest.raises(ValueError, match="boolean 'commands'"):
        live.control({"op": "pilot", "commands": "yes"})


def test_takeover_mode_sends_the_pilots_commands_only_while_it_corrects() -> None:
    """The expert watches the base stand still far from its goal, takes over, brings the
    robot there (the limiter relays its fresh commands) and hands back."""
    live = LiveSim(LiveConfig(task="group", seed=1, takeover=True))
    sent, events = [], []
    for _ in range(300):
        out = live.tick()
        pilot = [m for name, m in out if name == "pilot/cmd_vel"]
        events += [m.kind for name, m in out if name == "trial/event" and "takeover" in m.kind]
        sent.append(bool(pilot))
        if pilot:
            base = Twist(header=Header(), v=pilot[0].v, omega=pilot[0].omega, source="safety")
            live.on_base_cmd(base)
    assert not sent[0]  # the policy has the base at first
    assert events[:2] == ["takeover_start", "takeover_end"]
    assert 10 < sum(sent) < len(sent) - 10
    status = live.status()
    assert status["takeover"] is True and status["takeovers"] == events.count("takeover_start")
    # Off again by control: the pilot neither drives nor corrects.
    live.control({"op": "pilot", "takeover": False, "commands": False})
    assert "pilot/cmd_vel" not in topics(live.tick())
    with pytest.raises(ValueError, match="boolean 'commands' or 'takeover'"):
        live.control({"op": "pilot"})


def test_base_commands_drive_and_go_stale_in_sim_time() -> None:
    live = LiveSim(LiveConfig(task="group", seed=1, drive="base", speed=10.0))
    start = live.status()
    for _ in range(5):
        live.tick()
    robot = live._sim.world.state.robot
    assert robot.v == 0.0  # no command: the base stays put
    for _ in range(20):
        live.on_base_cmd(Twist(header=Header(), v=0.3, omega=0.0, source="safety"))
        live.tick()
    assert live._sim.world.state.robot.v > 0.2
    # No more commands: stale after command_timeout (0.5) of *sim* time, 5 ticks, at any
    # --speed, however little wall time passed.
    for _ in range(5):
        live.tick()
    assert live.stale_commands == 0
    for _ in range(20):
        live.tick()
    assert live._sim.world.state.robot.v == pytest.approx(0.0, abs=1e-9)
    assert live.stale_commands == 20
    assert start["drive"] == "base"


def test_control_ops() -> None:
    live = LiveSim(LiveConfig(task="group", seed=1))
    live.tick()
    assert live.control({"op": "pause"})["paused"] is True
    paused = live.tick()
    assert topics(paused) == ["clock"] and paused[0][1].paused  # stopped, not dead
    assert live.control({"op": "resume"})["paused"] is False
    before = live.status()["sim_time"]
    status = live.control({"op": "reset", "task": "follow", "seed": 9})
    assert (status["task"], status["seed"], status["episode"]) == ("follow", 9, 0)
    assert status["sim_time"] > before  # the clock runs on: one time line per sim process
    assert live.tick()[0][1].header.stamp == status["sim_time"]
    assert live.control({"op": "speed", "value": 4})["speed"] == 4.0
    assert live.period == pytest.approx(0.025)
    for bad in ({"op": "fly"}, {"op": "reset", "task": "dance"}, {"op": "speed", "value": -1}):
        with pytest.raises(ValueError):
            live.control(bad)


def _strip_seq(truth: SimTruth) -> bytes:
    truth.header.seq = 0
    return msgspec.json.encode(truth)


def test_live_service_publishes_what_the_lockstep_computes(router: str) -> None:
    """Same seed, same inputs: the live sim's truth equals the in-process stepper's."""
    n = 30
    got: list[SimTruth] = []
    done = threading.Event()

    def on_truth(msg: SimTruth) -> None:
        got.append(msg)
        if len(got) >= n:
            done.set()

    args = ZenohArgs(mode="client", connect=[router], robot="testbot")
    with Node("observer", args, handle_signals=False, announce=False, open_timeout=5) as node:
        node.subscribe("sim/truth", on_truth, capacity=1000)
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.sim", "--connect", router, "--robot", "testbot"]
            + ["--task", "group", "--seed", "5", "--drive", "pilot", "--speed", "10"],
            cwd=ROOT,
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert wait_for(done.is_set, timeout=30), proc.stderr.read() if proc.poll() else ""
            (reply,) = node.query("sim/control", {"op": "status"})
            assert reply.ok and reply.data["task"] == "group"
        finally:
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=10) == 0
    sim = SimStepper("group", seed=5)
    expected: dict[float, bytes] = {}
    for _ in range(n + 20):
        obs = sim.observe()
        twist, _ = sim.pilot_act()
        sim.advance(twist.v, twist.omega)
        expected[obs.truth.header.stamp] = _strip_seq(obs.truth)
    # Aligned by stamp: a first message published before the subscription
    # reached the router would be missing, which says nothing of determinism.
    assert got[0].header.stamp <= 0.2
    for message in got[:n]:
        assert _strip_seq(message) == expected[message.header.stamp]


def test_the_clock_waits_for_the_stack_then_starts() -> None:
    live = LiveSim(LiveConfig(task="group", seed=1))
    live.wait_for(["perception", "policy"], timeout=30.0, now=0.0)
    out = live.tick(now=1.0)
    assert topics(out) == ["clock"] and out[0][1].paused  # held: published, not running
    assert live.status()["waiting_for"] == ["perception", "policy"]
    live.on_alive("perception", "pc:1", True)
    live.on_alive("recorder", "pc:2", True)  # not waited for
    assert "sim/truth" not in topics(live.tick(now=2.0))
    live.on_alive("policy", "pc:3", True)
    first = live.tick(now=3.0)
    assert "sim/truth" in topics(first) and first[0][1].header.stamp == 0.0  # t = 0 now
    # Nobody comes: after the timeout the clock starts anyway.
    lonely = LiveSim(LiveConfig(task="group", seed=1))
    lonely.wait_for(["policy"], timeout=5.0, now=0.0)
    assert "sim/truth" not in topics(lonely.tick(now=4.9))
    assert "sim/truth" in topics(lonely.tick(now=5.0)) and lonely.status()["waiting_for"] == []
