"""The naive baseline: nearest-neighbour association, no filter. The tracker must beat it.

Per frame, RGB-D detections near a laser detection are averaged into it (a
crude fusion), then each track takes the nearest unclaimed detection within
`gate_distance` of its last position (greedy, nearest pairs first, no motion
prediction), jumps to it and takes its velocity from the finite difference.
A track missed more than `max_misses` frames in a row is dropped (held where it
was until then); one hit `confirm_hits` frames in a row is shown; every
detection left over starts a track. The target is the nearest shown track to
the pilot's point, and when it is lost, the nearest to where it was.

It works in the odom frame like the tracker, so that the comparison is about
association and filtering, not about motion compensation. Same interface as
`Tracker` (services/perception/common.PeopleTracker).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.messages import Detections, Header, TargetSelection, Tracks
from services.perception.common import (
    ChoiceFilter,
    PeopleTracker,
    Pose2D,
    detection_arrays,
    odom_to_robot,
    robot_to_odom,
    rotate_to_robot,
)
from services.perception.config import NaiveConfig
from services.perception.tracks import make_track


@dataclass
class _NaiveTrack:
    id: int
    x: float
    y: float
    vx: float
    vy: float
    confidence: float
    born: float
    last: float
    streak: int = 1
    misses: int = 0
    shown: bool = False


class NaiveTracker(PeopleTracker):
    """Greedy nearest neighbour on raw detections; see the module docstring."""

    def __init__(self, config: NaiveConfig | None = None) -> None:
        self.config = config or NaiveConfig()
        self._seq = 0
        self.reset()

    def reset(self) -> None:
        self.tracks: list[_NaiveTrack] = []
        self._next_id = 1
        self._stamp: float | None = None
        self._pose = Pose2D(0.0, 0.0, 0.0)
        self.target_id: int | None = None
        #: Why the target is its current track, as Tracker.target_reason.
        self.target_reason = "selection"
        self._pending: tuple[float, float] | None = None
        self._lost_at: tuple[float, float] | None = None
        self.choices = ChoiceFilter()

    def _points(
        self, pose: Pose2D, scans: Sequence[Detections]
    ) -> list[tuple[float, float, float]]:
        """This frame's detections in the odom frame, RGB-D fused into nearby laser ones."""
        cfg = self.config
        points: list[list[float]] = []
        for scan in sorted(scans, key=lambda s: s.sensor != "laser"):  # laser first
            zr, conf = detection_arrays(scan)
            if not len(zr):
                continue
            z = robot_to_odom(pose, zr)
            fresh: list[list[float]] = []
            for (x, y), c in zip(z.tolist(), conf.tolist(), strict=True):
                if scan.sensor != "laser":
                    near = [
                        p for p in points if math.hypot(p[0] - x, p[1] - y) <= cfg.fuse_distance
                    ]
                    if near:
                        p = min(near, key=lambda p: math.hypot(p[0] - x, p[1] - y))
                        p[0], p[1], p[2] = (p[0] + x) / 2, (p[1] + y) / 2, max(p[2], c)
                        continue
                fresh.append([x, y, c])
            points += fresh
        return [(p[0], p[1], p[2]) for p in points]

    def _pairs(self, points: list[tuple[float, float, float]]) -> list[tuple[int, int]]:
        """(track, point) pairs within the gate, nearest first."""
        if not self.tracks or not points:
            return []
        t = np.array([(t.x, t.y) for t in self.tracks])
        p = np.array([(p[0], p[1]) for p in points])
        dist = np.hypot(t[:, None, 0] - p[None, :, 0], t[:, None, 1] - p[None, :, 1])
        ti, pi = np.nonzero(dist <= self.config.gate_distance)
        order = np.argsort(dist[ti, pi], kind="stable")
        return list(zip(ti[order].tolist(), pi[order].tolist(), strict=True))

    def update(self, stamp: float, pose: Pose2D, scans: Sequence[Detections]) -> None:
        cfg = self.config
        if self._stamp is not None and stamp < self._stamp:
            self.reset()
        dt = 0.0 if self._stamp is None else stamp - self._stamp
        self._stamp, self._pose = stamp, pose
        points = self._points(pose, scans)
        used_t: set[int] = set()
        used_p: set[int] = set()
        for ti, pi in self._pairs(points):
            if ti in used_t or pi in used_p:
                continue
            used_t.add(ti)
            used_p.add(pi)
            t, (x, y, c) = self.tracks[ti], points[pi]
            if dt > 0:
                t.vx, t.vy = (x - t.x) / dt, (y - t.y) / dt
            t.x, t.y, t.confidence, t.last = x, y, c, stamp
            t.streak += 1
            t.misses = 0
            t.shown = t.shown or t.streak >= cfg.confirm_hits
        kept: list[_NaiveTrack] = []
        for ti, t in enumerate(self.tracks):
            if ti not in used_t:
                t.misses += 1
                t.streak = 0
            if t.misses <= cfg.max_misses:
                kept.append(t)
            elif t.id == self.target_id:
                self.target_id, self._lost_at = None, (t.x, t.y)
        for pi, (x, y, c) in enumerate(points):
            if pi not in used_p:
                kept.append(_NaiveTrack(self._next_id, x, y, 0.0, 0.0, c, stamp, stamp))
                kept[-1].shown = cfg.confirm_hits <= 1
                self._next_id += 1
        self.tracks = kept
        self._resolve()

    def _resolve(self) -> None:
        if self.target_id is not None:
            return
        point = self._pending or self._lost_at
        if point is None:
            return
        shown = [t for t in self.tracks if t.shown]
        near = [
            t
            for t in shown
            if math.hypot(t.x - point[0], t.y - point[1]) <= self.config.select_radius
        ]
        if near:
            best = min(near, key=lambda t: math.hypot(t.x - point[0], t.y - point[1]))
            # A target lost and taken again is a re-acquisition; else the pilot's choice.
            self.target_reason = "selection" if self._pending is not None else "reacquired"
            self.target_id, self._pending, self._lost_at = best.id, None, None

    def select(self, selection: TargetSelection, pose: Pose2D) -> None:
        if not self.choices.is_new(selection):
            return  # a refresh of the choice taken (common.ChoiceFilter)
        self._lost_at = None
        self.target_reason = "selection"
        if selection.track_id is not None:
            self.target_id, self._pending = selection.track_id, None
        elif selection.x is not None and selection.y is not None:
            point = robot_to_odom(pose, np.array([[selection.x, selection.y]]))[0]
            self.target_id, self._pending = None, (float(point[0]), float(point[1]))
        else:
            self.target_id, self._pending = None, None
        self._resolve()

    def output(self) -> Tracks:
        stamp = 0.0 if self._stamp is None else self._stamp
        header = Header(stamp=stamp, seq=self._seq, frame="base_link")
        self._seq += 1
        shown = [t for t in self.tracks if t.shown]
        if not shown:
            return Tracks(header=header, tracks=[], target_id=None)
        xy = odom_to_robot(self._pose, np.array([(t.x, t.y) for t in shown]))
        v = rotate_to_robot(self._pose, np.array([(t.vx, t.vy) for t in shown]))
        tracks = [
            make_track(
                t.id,
                float(xy[k, 0]),
                float(xy[k, 1]),
                float(v[k, 0]),
                float(v[k, 1]),
                min(max(t.confidence, 0.0), 1.0),
                max(stamp - t.born, 0.0),
                t.id == self.target_id,
            )
            for k, t in enumerate(shown)
        ]
        target = self.target_id if any(t.is_target for t in tracks) else None
        return Tracks(header=header, tracks=tracks, target_id=target)
