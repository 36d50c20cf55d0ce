"""`python -m services.perception`: the people tracker live.

Subscribes sensors/laser, sensors/rgbd, base/odom and pilot/target; publishes
perception/tracks once per sensor frame (a stamp's laser and RGB-D scans,
services/perception/inputs.py), in the robot frame at that stamp, and a
`trial/event` of kind "target_switch" each time the target moves to another
track (services/perception/switches.py).

    --algorithm tracker|naive       the Kalman tracker (default) or its baseline
    --perception-config FILE        PerceptionServiceConfig overrides, JSON or YAML
                                    (e.g. {"tracker": {"gate_chi2": 11.8}})

Bad input never stops it: malformed, stale, out-of-order and duplicate
messages are dropped and counted. Each drop shows in `telesocial top` as a
rejection (REJ) on its topic, and by reason in the node's counters
(`telesocial top --json`: services.perception.counters, e.g.
"dropped_stale_sensors_laser"), with the tracker's own counters ("tracker_births",
"tracker_deleted", ...).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

from schemas.messages import Detections, Odometry, TargetSelection
from services.perception.common import PeopleTracker
from services.perception.config import PerceptionServiceConfig
from services.perception.inputs import Frame, FrameAssembler
from services.perception.naive import NaiveTracker
from services.perception.switches import TargetSwitchWatch
from services.perception.tracker import Tracker
from telesocial.config import load_file, with_overrides
from telesocial.node import Node
from telesocial.service import service_main

#: Timeouts of incomplete frames are checked this often (s).
POLL_PERIOD = 0.01
TOPICS = ("sensors/laser", "sensors/rgbd", "base/odom", "pilot/target")


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--perception-config", type=Path, help="PerceptionServiceConfig overrides, JSON or YAML"
    )
    parser.add_argument(
        "--algorithm", choices=("tracker", "naive"), help="default: the config's (tracker)"
    )


def make_tracker(config: PerceptionServiceConfig) -> PeopleTracker:
    if config.algorithm == "naive":
        return NaiveTracker(config.naive)
    return Tracker(config.tracker)


class PerceptionService:
    """The frame assembler and the tracker wired to a node; one lock keeps frames in order."""

    def __init__(self, node: Node, config: PerceptionServiceConfig) -> None:
        self.node = node
        self.config = config
        self.tracker = make_tracker(config)
        self.frames = FrameAssembler(config)
        self.switches = TargetSwitchWatch()
        self._lock = threading.Lock()
        self._subscriptions: dict[str, Any] = {}
        self._reported: Counter[str] = Counter()

    def subscribe(self) -> None:
        handlers = {
            "sensors/laser": self.on_laser,
            "sensors/rgbd": self.on_rgbd,
            "base/odom": self.on_odom,
            "pilot/target": self.on_selection,
        }
        # Queues of a few frames: a tracker that fell behind should drop old frames
        # (counted by the Node), not lag; a selection is rare and must not be lost.
        for name in TOPICS:
            capacity = 64 if name == "pilot/target" else 8
            self._subscriptions[name] = self.node.subscribe(name, handlers[name], capacity=capacity)

    def on_laser(self, scan: Detections) -> None:
        self._input("sensors/laser", lambda now: self.frames.on_scan("sensors/laser", scan, now))

    def on_rgbd(self, scan: Detections) -> None:
        self._input("sensors/rgbd", lambda now: self.frames.on_scan("sensors/rgbd", scan, now))

    def on_odom(self, odom: Odometry) -> None:
        self._input("base/odom", lambda now: self.frames.on_odom(odom, now))

    def on_selection(self, selection: TargetSelection) -> None:
        self._input("pilot/target", lambda now: self.frames.on_selection(selection, now))

    def poll(self) -> None:
        self._input(None, self.frames.poll)

    def _input(self, topic: str | None, feed: Any) -> None:
        with self._lock:
            frames = feed(time.monotonic())
            for frame in frames:
                self._run(frame)
            self._report(topic)

    def _run(self, frame: Frame) -> None:
        tracker = self.tracker
        if frame.reset:
            tracker.reset()
            self.switches.reset()
        tracker.update(frame.stamp, frame.pose, frame.scans)
        for selection, pose in frame.selections:
            tracker.select(selection, pose)
        tracks = tracker.output()
        self.node.publish("perception/tracks", tracks)
        # Every move of is_target to another track, with why (services/perception/switches.py).
        event = self.switches.check(tracks, getattr(tracker, "target_reason", "unknown"))
        if event is not None:
            self.node.publish("trial/event", event)

    def _report(self, topic: str | None) -> None:
        """New counts to the node's counters; drops also as rejections of their topic.

        A drop is always found while handling a message of its own topic, on that
        subscription's worker thread, the thread that owns its `rejected` counter.
        """
        counts = dict(self.frames.counts)
        stats = getattr(self.tracker, "stats", {})
        counts.update({f"tracker_{k}": v for k, v in stats.items()})
        for name, value in counts.items():
            new = value - self._reported[name]
            if new <= 0:
                continue
            self._reported[name] = value
            self.node.count(name, new)
            if topic is not None and name.startswith("dropped_"):
                sub = self._subscriptions.get(topic)
                if sub is not None and name.endswith(topic.replace("/", "_")):
                    sub.rejected += new


def load_config(ns: argparse.Namespace) -> PerceptionServiceConfig:
    path = getattr(ns, "perception_config", None)
    config = load_file(PerceptionServiceConfig, path) if path else PerceptionServiceConfig()
    if getattr(ns, "algorithm", None):
        config = with_overrides(config, {"algorithm": ns.algorithm})
    return config


def start(node: Node, ns: argparse.Namespace) -> PerceptionService:
    service = PerceptionService(node, load_config(ns))
    service.subscribe()
    node.every(POLL_PERIOD, service.poll, name="frames")
    return service


if __name__ == "__main__":
    sys.exit(service_main("perception", start, description=__doc__ or "", add_args=add_args))
