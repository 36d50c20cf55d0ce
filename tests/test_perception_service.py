"""The real perception service as a subprocess on a real Zenoh router.

It tracks what the simulator sends exactly as the library does in lockstep
(message for message), and bad input (undecodable, malformed, stale, out of
order) is dropped and counted while it goes on publishing.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from schemas.messages import Detection, Detections, Header, TargetSelection, Tracks
from services.perception.common import pose_of
from services.perception.tracker import Tracker
from services.sim.stepper import SimStepper
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import wait_for

ROOT = Path(__file__).resolve().parents[1]
ROBOT = "percbot"
TICKS = 60


@pytest.fixture
def service(router: str, tmp_path: Path):
    # A frame waits for all its inputs here however loaded the test machine is: the
    # comparison with lockstep is exact, a frame gone without its camera scan is not.
    config = tmp_path / "perception.json"
    config.write_text('{"frame_wait": 2.0}')
    argv = ["--connect", router, "--robot", ROBOT, "--perception-config", str(config)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.perception", *argv],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _tracks_at(sub, stamp: float, timeout: float = 3.0) -> Tracks | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = sub.recv(timeout=0.1)
        if msg is not None and msg.header.stamp == stamp:
            return msg
    return None


def _stats(node: Node) -> dict:
    replies = node.query("node/perception/stats")
    return replies[0].data if replies and replies[0].ok else {}


def test_live_service_tracks_like_lockstep_and_survives_bad_input(router: str, service) -> None:
    args = ZenohArgs(mode="client", connect=[router], robot=ROBOT)
    with Node("tester", args, handle_signals=False, announce=False) as node:
        tracks_sub = node.subscribe("perception/tracks", capacity=1024)

        # Up and subscribed: the stats queryable comes first, the subscriptions just after.
        def subscribed() -> bool:
            return "pilot/target" in _stats(node).get("subscriptions", {})

        assert wait_for(subscribed, timeout=30.0), service.stdout.read()
        time.sleep(0.2)  # the router propagates the subscriptions to this client
        sim = SimStepper("follow", seed=3)
        reference = Tracker()
        stamps = []

        def tick(bad=None) -> tuple[Tracks | None, Tracks]:
            obs = sim.observe()
            pilot, selection = sim.pilot_act()
            stamp = obs.laser.header.stamp
            if selection is not None:
                node.publish("pilot/target", selection)
                time.sleep(0.05)  # handled before its frame, as lockstep has it
            if bad is not None:
                bad(stamp)
            node.publish("base/odom", obs.odom)
            node.publish("sensors/laser", obs.laser)
            node.publish("sensors/rgbd", obs.rgbd)
            pose = pose_of(obs.odom)
            reference.update(stamp, pose, [obs.laser, obs.rgbd])
            if selection is not None:
                reference.select(selection, pose)
            expected = reference.output()
            got = _tracks_at(tracks_sub, stamp)
            sim.advance(pilot.v, pilot.omega)
            stamps.append(stamp)
            return got, expected

        for k in range(TICKS):
            got, expected = tick()
            assert got is not None, k
            assert got.tracks == expected.tracks and got.target_id == expected.target_id
        assert any(t.is_target for t in got.tracks)

        # Now the bad input, one kind per tick, and the tracks keep coming.
        laser_key = node.key("sensors/laser")

        def undecodable(stamp: float) -> None:
            node.session.put(laser_key, b"\x00not a message")

        def malformed(stamp: float) -> None:
            node.publish("sensors/laser", Detections(header=Header(stamp=stamp), sensor="rgbd"))

        def stale(stamp: float) -> None:
            node.publish(
                "sensors/laser", Detections(header=Header(stamp=stamp - 3), sensor="laser")
            )

        def out_of_order(stamp: float) -> None:
            old = Detections(
                header=Header(stamp=stamps[-5]),
                sensor="laser",
                detections=[Detection(x=1.0, y=1.0)],
            )
            node.publish("sensors/laser", old)

        def bad_selection(stamp: float) -> None:
            node.publish(
                "pilot/target", TargetSelection(header=Header(stamp=stamp, frame="map"), x=1, y=1)
            )

        for bad in (undecodable, malformed, stale, out_of_order, bad_selection, None, None):
            got, expected = tick(bad)
            assert got is not None, bad
            # Nothing bad changed what it tracks.
            assert got.tracks == expected.tracks, bad

        def counted() -> bool:
            stats = _stats(node)
            counters = stats.get("counters", {})
            return (
                counters.get("dropped_malformed_sensors_laser") == 1
                and counters.get("dropped_stale_sensors_laser") == 1
                and counters.get("dropped_out_of_order_sensors_laser") == 1
                and counters.get("dropped_malformed_pilot_target") == 1
                # REJ in `telesocial top`: the undecodable one and the three dropped.
                and stats["subscriptions"]["sensors/laser"]["rejected"] == 4
                and stats["subscriptions"]["pilot/target"]["rejected"] == 1
            )

        assert wait_for(counted, timeout=5.0), _stats(node)
        stats = _stats(node)
        assert stats["counters"]["frames"] >= TICKS + 7
        assert stats["counters"]["tracker_confirmed"] >= 2
        assert stats["subscriptions"]["sensors/laser"]["errors"] == 0
    service.send_signal(signal.SIGTERM)
    assert service.wait(timeout=10) == 0
