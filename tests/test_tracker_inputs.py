"""The perception service's input handling without Zenoh: frames, order, drops, resets."""

from __future__ import annotations

import math

import pytest

from schemas.messages import Detection, Detections, Header, Odometry, TargetSelection
from services.perception.common import IDENTITY, Pose2D
from services.perception.config import PerceptionServiceConfig
from services.perception.inputs import FrameAssembler


def scan(sensor: str, stamp: float, n: int = 1, frame: str = "base_link") -> Detections:
    return Detections(
        header=Header(stamp=stamp, frame=frame),
        sensor=sensor,  # type: ignore[arg-type]
        detections=[Detection(x=2.0 + i, y=0.0) for i in range(n)],
    )


def odom(stamp: float, x: float = 0.0, theta: float = 0.0) -> Odometry:
    return Odometry(header=Header(stamp=stamp, frame="odom"), x=x, y=0.0, theta=theta)


def feed_tick(a: FrameAssembler, stamp: float, now: float, x: float = 0.0) -> list:
    out = a.on_scan("sensors/laser", scan("laser", stamp), now)
    out += a.on_scan("sensors/rgbd", scan("rgbd", stamp), now)
    out += a.on_odom(odom(stamp, x), now)
    return out


def test_a_frame_goes_when_both_sensors_and_the_odometry_are_in() -> None:
    a = FrameAssembler()
    assert a.on_odom(odom(0.0), 0.0) == []
    assert a.on_scan("sensors/rgbd", scan("rgbd", 0.1), 0.0) == []
    assert a.on_scan("sensors/laser", scan("laser", 0.1), 0.0) == []  # odometry not there yet
    [frame] = a.on_odom(odom(0.1, x=0.5), 0.01)
    assert frame.stamp == 0.1
    assert [s.sensor for s in frame.scans] == ["laser", "rgbd"]  # the lockstep order
    assert frame.pose == Pose2D(0.5, 0.0, 0.0)
    assert not frame.reset


def test_frames_come_out_in_stamp_order_whatever_the_arrival_order() -> None:
    a = FrameAssembler()
    feed_tick(a, 0.0, 0.0)
    out = a.on_scan("sensors/laser", scan("laser", 0.2), 0.1)
    out += a.on_scan("sensors/laser", scan("laser", 0.1), 0.1)
    out += a.on_scan("sensors/rgbd", scan("rgbd", 0.2), 0.1)
    out += a.on_scan("sensors/rgbd", scan("rgbd", 0.1), 0.1)
    out += a.on_odom(odom(0.1), 0.1) + a.on_odom(odom(0.2), 0.1)
    assert [f.stamp for f in out] == [0.1, 0.2]


def test_a_missing_sensor_is_waited_for_only_frame_wait() -> None:
    cfg = PerceptionServiceConfig(frame_wait=0.05, sensor_timeout=1.0)
    a = FrameAssembler(cfg)
    feed_tick(a, 0.0, 0.0)
    assert a.on_scan("sensors/laser", scan("laser", 0.1), 0.1) == []
    assert a.on_odom(odom(0.1), 0.1) == []  # the camera is still waited for...
    assert a.poll(0.12) == []
    [frame] = a.poll(0.16)  # ...but not for longer than frame_wait
    assert [s.sensor for s in frame.scans] == ["laser"]
    assert a.counts["frames_incomplete"] == 1
    # A sensor unheard for sensor_timeout is no longer waited for at all.
    [frame] = a.on_scan("sensors/laser", scan("laser", 0.2), 2.0)
    assert frame.stamp == 0.2 and len(frame.scans) == 1


def test_at_start_the_sensors_not_heard_yet_are_waited_for() -> None:
    a = FrameAssembler()
    assert a.on_scan("sensors/laser", scan("laser", 0.0), 0.0) == []
    assert a.on_scan("sensors/rgbd", scan("rgbd", 0.0), 0.0) == []
    [frame] = a.on_odom(odom(0.0), 0.0)
    assert len(frame.scans) == 2


def test_without_odometry_frames_still_go_in_the_robot_frame() -> None:
    a = FrameAssembler()
    out = a.on_scan("sensors/laser", scan("laser", 0.0), 0.0)
    out += a.on_scan("sensors/rgbd", scan("rgbd", 0.0), 0.0)
    out += a.poll(2.0)  # no odometry came for longer than sensor_timeout
    assert len(out) == 1 and out[0].pose == IDENTITY
    assert a.counts["frames_without_odom"] == 1


@pytest.mark.parametrize(
    ("topic", "message", "reason"),
    [
        ("sensors/laser", scan("rgbd", 0.3), "malformed"),  # the wrong sensor on the topic
        ("sensors/laser", scan("laser", 0.3, frame="map"), "malformed"),
        ("sensors/laser", scan("laser", 0.3, n=201), "malformed"),
        ("sensors/laser", scan("laser", 0.05), "out_of_order"),  # before the last frame
        ("sensors/laser", scan("laser", 0.1), "out_of_order"),  # that very frame again
    ],
)
def test_bad_scans_are_dropped_and_counted(topic: str, message: Detections, reason: str) -> None:
    a = FrameAssembler()
    feed_tick(a, 0.0, 0.0)
    feed_tick(a, 0.1, 0.0)
    assert a.counts["frames"] == 2
    assert a.on_scan(topic, message, 0.0) == []
    assert a.counts[f"dropped_{reason}_{topic.replace('/', '_')}"] == 1
    assert a.counts["frames"] == 2


def test_stale_duplicate_and_far_detections() -> None:
    a = FrameAssembler()
    feed_tick(a, 5.0, 0.0)
    a.on_scan("sensors/laser", scan("laser", 5.1), 0.0)
    a.on_scan("sensors/laser", scan("laser", 5.1), 0.0)
    assert a.counts["dropped_duplicate_sensors_laser"] == 1
    a.on_scan("sensors/rgbd", scan("rgbd", 4.0), 0.0)  # 1.1 s behind the newest stamp
    assert a.counts["dropped_stale_sensors_rgbd"] == 1
    a.on_odom(odom(5.05), 0.0)
    a.on_odom(odom(5.02), 0.0)
    assert a.counts["dropped_out_of_order_base_odom"] == 1
    far = Detections(
        header=Header(stamp=5.2),
        sensor="laser",
        detections=[Detection(x=1.0, y=0.0), Detection(x=1e9, y=0.0)],
    )
    a.on_scan("sensors/laser", far, 0.0)
    out = a.on_scan("sensors/rgbd", scan("rgbd", 5.2), 0.0) + a.on_odom(odom(5.2), 0.0)
    out += a.poll(1.0)  # 5.1 never gets its camera frame: it goes after frame_wait
    assert [f.stamp for f in out] == [5.1, 5.2]
    assert a.counts["detections_out_of_range"] == 1
    assert [len(s.detections) for s in out[-1].scans] == [1, 1]


def test_a_clock_that_jumps_back_restarts_the_tracker() -> None:
    a = FrameAssembler()
    for k in range(3):
        feed_tick(a, 100.0 + 0.1 * k, 0.0)
    [frame] = feed_tick(a, 0.0, 0.0)  # the simulator was reset: its clock starts at 0
    assert frame.reset and frame.stamp == 0.0
    assert a.counts["clock_resets"] == 1
    [frame] = feed_tick(a, 0.1, 0.0)
    assert not frame.reset


def test_odometry_that_jumps_restarts_the_tracker() -> None:
    a = FrameAssembler()
    feed_tick(a, 0.0, 0.0, x=3.0)
    [frame] = feed_tick(a, 0.1, 0.0, x=0.0)  # a new odom frame (a new episode)
    assert frame.reset and a.counts["odom_resets"] == 1


def test_poses_between_odometry_messages_are_interpolated() -> None:
    a = FrameAssembler()
    a.on_odom(odom(1.0, x=1.0, theta=math.pi - 0.1), 0.0)
    a.on_odom(odom(1.2, x=1.4, theta=-math.pi + 0.1), 0.0)
    pose = a.pose_at(1.1)
    assert pose.x == pytest.approx(1.2)
    # Across the ±pi seam the short way round, not through 0.
    assert abs(pose.theta) == pytest.approx(math.pi)
    assert a.pose_at(1.2) == Pose2D(1.4, 0.0, -math.pi + 0.1)


def test_selections_go_with_the_first_frame_at_or_after_their_stamp() -> None:
    a = FrameAssembler()
    feed_tick(a, 0.0, 0.0, x=0.0)
    late = TargetSelection(header=Header(stamp=0.0), x=2.0, y=0.0)  # after its frame went
    ahead = TargetSelection(header=Header(stamp=0.2), x=2.0, y=0.0)
    a.on_selection(late, 0.0)
    a.on_selection(ahead, 0.0)
    [frame] = feed_tick(a, 0.1, 0.0, x=0.5)
    assert [s for s, _ in frame.selections] == [late]
    assert frame.selections[0][1] == Pose2D(0.0, 0.0, 0.0)  # placed at its own stamp
    [frame] = feed_tick(a, 0.2, 0.0, x=1.0)
    assert [s for s, _ in frame.selections] == [ahead]
    bad = TargetSelection(header=Header(stamp=0.3, frame="map"), x=1.0, y=1.0)
    a.on_selection(bad, 0.0)
    assert a.counts["dropped_malformed_pilot_target"] == 1
