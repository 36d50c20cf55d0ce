"""The perception service's inputs, made into tracker frames: ordered, checked, counted.

Live, each sensor and the odometry come on topics of their own, on threads of
their own, in any order, and sometimes late, twice, broken or not at all. The
`FrameAssembler` turns them into what the tracker needs, in stamp order: one
frame per stamp with each expected sensor's scan (laser first, then RGB-D,
the order the lockstep runner has), the odometry pose at that stamp, and the
pilot's selections up to it. It knows nothing of Zenoh and takes the wall
clock as an argument, so the tests drive it directly.

A frame goes to the tracker when every expected sensor has sent its scan for
that stamp and the odometry has reached it, or after `frame_wait` (wall) if
something is missing; sensors unheard for `sensor_timeout` are not waited for.
While the pilot refreshes its choice every frame (the simulator's pilot does,
right after the frame's sensors), a frame also waits for the selection of its
own stamp: a new choice then lands in the frame it was made in, as in the
lockstep runner, rather than in this frame or the next by a race between
subscription threads. A frame released by `frame_wait` without it ends the
waiting until the pilot refreshes every frame again (an operator's choices
are occasional: nothing waits for them).

What is dropped, and counted (`counts`, "dropped_<reason>_<topic>"):

- malformed: a scan whose `sensor` field is not its topic's, a frame other
  than base_link (there is no transform here), more than `max_detections`
  detections; a selection point not in base_link. Single detections farther
  than `max_coordinate` are dropped from their scan ("detections_out_of_range");
- stale: a stamp more than `max_lag` behind the newest stamp seen on any input;
- out of order: a scan or selection for a stamp at or before the last frame
  the tracker has had, an odometry message older than the newest one;
- duplicate: a second scan of one sensor for one pending stamp.

Two things restart the tracker rather than being dropped: stamps that jump
back by more than `reset_jump` (a new clock: the simulator was reset), and an
odometry pose that jumps by more than `odom_jump` m (or rad) between two
messages (the odom frame was re-initialised; tracks kept in it would be wrong).
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import Counter, deque
from dataclasses import dataclass, field

import msgspec

from schemas.messages import Detections, Odometry, TargetSelection
from services.perception.common import IDENTITY, Pose2D
from services.perception.config import PerceptionServiceConfig

log = logging.getLogger(__name__)

#: Odometry kept to place frames and selections in time (10-50 Hz: seconds of it).
_ODOM_HISTORY = 256
#: Selections waiting for their frame.
_MAX_SELECTIONS = 8


@dataclass
class Frame:
    """One frame for the tracker."""

    stamp: float
    scans: list[Detections]
    pose: Pose2D
    #: The pilot's selections up to this stamp, each with the pose at its own stamp.
    selections: list[tuple[TargetSelection, Pose2D]] = field(default_factory=list)
    #: Restart the tracker before this frame (new clock or re-initialised odometry).
    reset: bool = False


@dataclass
class _Pending:
    scans: dict[str, Detections]
    since: float  # wall time of its first scan


class FrameAssembler:
    """Checks inputs and releases tracker frames in stamp order; see the module docstring."""

    def __init__(self, config: PerceptionServiceConfig | None = None) -> None:
        self.config = config or PerceptionServiceConfig()
        self.counts: Counter[str] = Counter()
        self._pending: dict[float, _Pending] = {}
        self._odom: deque[tuple[float, Pose2D]] = deque(maxlen=_ODOM_HISTORY)
        self._selections: list[TargetSelection] = []
        self._heard: dict[str, float] = {}  # input -> wall time last heard
        self._newest: float | None = None  # newest stamp seen on any input
        self._done: float | None = None  # stamp of the last frame released
        self._reset_next = False
        self._started: float | None = None  # wall time of the first input
        self._selected: float | None = None  # newest selection stamp
        self._pilot_per_frame = False  # the pilot refreshes its choice at every frame stamp

    # -- bookkeeping -------------------------------------------------------

    def _drop(self, reason: str, topic: str) -> None:
        self.counts[f"dropped_{reason}_{topic.replace('/', '_')}"] += 1

    def _restart(self, reason: str, stamp: float) -> None:
        """Forget what came before `stamp`: the next frame restarts the tracker.

        Scans already waiting at or after `stamp` belong to the new run (a sensor
        frame and the odometry of one instant arrive in any order) and stay.
        """
        self.counts[reason] += 1
        log.info("perception: %s, the tracker starts again", reason.replace("_", " "))
        for old in [s for s in self._pending if s < stamp or reason == "clock_resets"]:
            del self._pending[old]
            self.counts["frames_dropped_at_reset"] += 1
        self._odom.clear()
        self._selections = [s for s in self._selections if s.header.stamp >= stamp]
        self._selected = max((s.header.stamp for s in self._selections), default=None)
        self._newest = stamp
        self._done = None
        self._reset_next = True

    def _check_stamp(self, stamp: float, topic: str) -> bool:
        """Stale or new-clock handling shared by every input; False: dropped."""
        cfg = self.config
        if self._newest is not None and stamp < self._newest - cfg.reset_jump:
            self._restart("clock_resets", stamp)
        elif self._newest is not None and stamp < self._newest - cfg.max_lag:
            self._drop("stale", topic)
            return False
        self._newest = stamp if self._newest is None else max(self._newest, stamp)
        return True

    # -- inputs ------------------------------------------------------------

    def _first_input(self, now: float) -> None:
        """The first input starts the startup grace (sensors not heard yet are waited
        for): from the first message, not from the first poll, which a service's timer
        makes long before a stream (a simulator, a replay) begins."""
        if self._started is None:
            self._started = now

    def on_scan(self, topic: str, scan: Detections, now: float) -> list[Frame]:
        """A laser or RGB-D frame from `topic` ("sensors/laser" or "sensors/rgbd")."""
        self._first_input(now)
        cfg = self.config
        sensor = topic.rsplit("/", 1)[-1]
        if (
            scan.sensor != sensor
            or scan.header.frame != "base_link"
            or len(scan.detections) > cfg.max_detections
        ):
            self._drop("malformed", topic)
            return self.poll(now)
        far = [
            d
            for d in scan.detections
            if not (abs(d.x) <= cfg.max_coordinate and abs(d.y) <= cfg.max_coordinate)
        ]
        if far:
            self.counts["detections_out_of_range"] += len(far)
            kept = [d for d in scan.detections if d not in far]
            scan = msgspec.structs.replace(scan, detections=kept)
        stamp = scan.header.stamp
        if not self._check_stamp(stamp, topic):
            return self.poll(now)
        if self._done is not None and stamp <= self._done:
            self._drop("out_of_order", topic)
            return self.poll(now)
        self._heard[sensor] = now
        pending = self._pending.setdefault(stamp, _Pending({}, now))
        if sensor in pending.scans:
            self._drop("duplicate", topic)
        else:
            pending.scans[sensor] = scan
        return self.poll(now)

    def on_odom(self, odom: Odometry, now: float) -> list[Frame]:
        self._first_input(now)
        cfg = self.config
        stamp = odom.header.stamp
        if not self._check_stamp(stamp, "base/odom"):
            return self.poll(now)
        pose = Pose2D(odom.x, odom.y, odom.theta)
        if self._odom:
            last_stamp, last = self._odom[-1]
            if stamp <= last_stamp:
                self._drop("out_of_order", "base/odom")
                return self.poll(now)
            turn = abs(math.remainder(pose.theta - last.theta, 2 * math.pi))
            if math.hypot(pose.x - last.x, pose.y - last.y) > cfg.odom_jump or turn > cfg.odom_jump:
                self._restart("odom_resets", stamp)
        self._heard["odom"] = now
        self._odom.append((stamp, pose))
        return self.poll(now)

    def on_selection(self, selection: TargetSelection, now: float) -> list[Frame]:
        self._first_input(now)
        has_point = selection.x is not None
        if has_point and selection.header.frame != "base_link":
            self._drop("malformed", "pilot/target")
            return self.poll(now)
        if not self._check_stamp(selection.header.stamp, "pilot/target"):
            return self.poll(now)
        # A late selection still says what the pilot wants: it goes with the next frame,
        # placed with the odometry at its own stamp.
        stamp = selection.header.stamp
        # A choice for a frame not yet released (or this one): the pilot is keeping up.
        self._pilot_per_frame = self._done is None or stamp >= self._done
        self._selected = stamp if self._selected is None else max(self._selected, stamp)
        self._selections.append(selection)
        del self._selections[:-_MAX_SELECTIONS]
        return self.poll(now)

    # -- output ------------------------------------------------------------

    def _alive(self, name: str, now: float) -> bool:
        """Heard lately, or not yet heard at all but the service just started: waited for."""
        heard = self._heard.get(name)
        if heard is None:
            heard = self._started
        return heard is not None and now - heard <= self.config.sensor_timeout

    def _ready(self, stamp: float, pending: _Pending, now: float) -> bool:
        cfg = self.config
        if now - pending.since >= cfg.frame_wait or len(self._pending) > cfg.max_pending:
            return True
        for sensor in cfg.sensors:
            if sensor not in pending.scans and self._alive(sensor, now):
                return False
        if self._alive("odom", now) and (not self._odom or self._odom[-1][0] < stamp):
            return False
        if self._pilot_per_frame and (self._selected is None or self._selected < stamp):
            return False
        return True

    def poll(self, now: float) -> list[Frame]:
        """The frames ready now, oldest first (call it on a timer too, for the timeouts)."""
        out: list[Frame] = []
        while self._pending:
            stamp = min(self._pending)
            pending = self._pending[stamp]
            if not self._ready(stamp, pending, now):
                break
            if self._pilot_per_frame and (self._selected is None or self._selected < stamp):
                self._pilot_per_frame = False  # released by frame_wait: the pilot stopped
            del self._pending[stamp]
            order = [s for s in ("laser", "rgbd") if s in pending.scans]
            if len(order) < len(self.config.sensors):
                self.counts["frames_incomplete"] += 1
            frame = Frame(
                stamp=stamp,
                scans=[pending.scans[s] for s in order],
                pose=self.pose_at(stamp),
                reset=self._reset_next,
            )
            self._reset_next = False
            waiting = []
            for selection in self._selections:
                if selection.header.stamp <= stamp:
                    frame.selections.append((selection, self.pose_at(selection.header.stamp)))
                else:
                    waiting.append(selection)
            self._selections = waiting
            self._done = stamp
            self.counts["frames"] += 1
            out.append(frame)
        return out

    def pose_at(self, stamp: float) -> Pose2D:
        """The odometry pose at `stamp`: exact, interpolated, or the nearest (counted if far)."""
        if not self._odom:
            self.counts["frames_without_odom"] += 1
            return IDENTITY
        stamps = [s for s, _ in self._odom]
        k = bisect.bisect_left(stamps, stamp)
        if k < len(stamps) and stamps[k] == stamp:
            return self._odom[k][1]
        if 0 < k < len(stamps):
            (s0, a), (s1, b) = self._odom[k - 1], self._odom[k]
            w = (stamp - s0) / (s1 - s0)
            turn = math.remainder(b.theta - a.theta, 2 * math.pi)
            return Pose2D(
                a.x + w * (b.x - a.x),
                a.y + w * (b.y - a.y),
                math.remainder(a.theta + w * turn, 2 * math.pi),
            )
        nearest_stamp, pose = self._odom[0] if k == 0 else self._odom[-1]
        if abs(nearest_stamp - stamp) > self.config.odom_max_gap:
            self.counts["odom_gaps"] += 1
        return pose
