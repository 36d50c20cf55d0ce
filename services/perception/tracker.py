"""The people tracker: laser + RGB-D fusion with one constant-velocity Kalman filter per person.

One frame (`step`):

1. every filter is predicted to the frame's stamp (services/perception/kalman.py);
   state lives in the odom frame, so a person standing still stays still however
   the robot drives;
2. each sensor's scan updates the filters in turn (sequential updates: laser,
   then RGB-D), with its own noise: the laser's σ is the same in every
   direction, the RGB-D's grows with depth along the ray and stays small across
   it. Detections are assigned by global nearest neighbour inside a Mahalanobis
   gate (services/perception/association.py), confirmed tracks served first (a
   tentative track pays TENTATIVE_COST more for any detection, so it only gets
   what no confirmed track can explain); detections left over start tentative
   tracks, unless they are a second echo of a track already there;
3. track management: a tentative track is confirmed after `confirm_hits` hits
   (of detections scoring at least `confirm_min_confidence`) in its first
   `confirm_window` frames, else deleted. A confirmed track is deleted after
   `max_misses` frames in a row in which a sensor should have seen it and did
   not, when its detection rate sinks below `min_detection_rate` (what gives
   furniture legs away), or when it has been unseen for `max_coast` s however
   that came about; mature tracks and the target are allowed more. For them a
   miss is only a miss where a sensor looks and no nearer track hides the
   person (a young track's misses stand, to keep that test off most tracks). Two
   tracks on one person are merged. A newly confirmed track where a track lost
   from sight (or deleted in the last `relink_max_age` s) could have walked to
   continues that track under its old id: occlusions longer than a filter can
   bridge do not cost the person their identity;
4. the target (services/perception/target.py) follows the pilot's selection;
   while unseen, it goes on as a track just born where the person could have come
   out (`_continue_target`: the robustness grid showed a target hidden behind its
   companion coasting off while a new track took the person);
5. the confirmed tracks seen within `publish_max_gap` (and the target, always)
   go out in the robot frame, by services/perception/tracks.make_track.

Every threshold is a TrackerConfig field (services/perception/config.py, with
the table of defaults and why).

Cost (bench/tracker_cost.py measures it): the filters are batched arrays, the
per-track bookkeeping is one float table (`self.table`, a row per track), and
the few per-row decisions a frame needs run as a plain loop over it, which at
these sizes costs less than the numpy calls it would take.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np

from schemas.messages import Detections, Header, TargetSelection, Track, Tracks
from services.perception.appearance import Looks, descriptors
from services.perception.association import gnn
from services.perception.common import ChoiceFilter, PeopleTracker, Pose2D, detection_arrays
from services.perception.config import TrackerConfig
from services.perception.kalman import FilterBank
from services.perception.target import TargetKeeper, TrackView
from services.perception.tracks import make_track

log = logging.getLogger(__name__)

# Columns of the track table. Flags are 0.0 / 1.0.
ID, BORN, LAST_HIT, FRAMES, GOOD_HITS, MISSES, RATE, CONFIRMED = range(8)
# Per-frame columns, reset every frame: hit by any scan, hit by a confident
# detection, expected (some scan's sensor looks at it and it is not hidden), and
# which sensor looks at it (in its range and field of view, not hidden behind a
# nearer track), from the predicted positions.
HIT, GOOD, EXPECTED, LOOKS_LASER, LOOKS_RGBD = range(8, 13)
# Where the track was when last seen (odom frame).
SEEN_X, SEEN_Y = 13, 14
# Near the camera's view (within the gate of it): the tracks an RGB-D detection can go to.
NEAR_RGBD = 15
# How long the track had gone unseen when it was last hit (inf: it was born then).
PREV_GAP = 16
# Where the track was born (odom frame): where a track appears tells who it may be.
BORN_X, BORN_Y = 17, 18
# Camera frames in a row in which the person at the track looked like someone else
# (a detection right there that its looks refused), while none was given to it.
CONFLICTS = 19
_COLUMNS = 20
_LOOKS = {"laser": LOOKS_LASER, "rgbd": LOOKS_RGBD}

#: What a tentative track pays on top of its cost for any detection (see step 2).
TENTATIVE_COST = 1000.0
#: Pairs up to which an occlusion test runs in plain Python rather than numpy.
_SMALL = 48
#: Track-detection pairs up to which a scan is associated in plain Python (`_scan_small`).
_SMALL_SCAN = 40
#: A track born this long before the target was last seen may be the target's own
#: (started on its last detections): as target.py's margin.
_BORN_MARGIN = 0.3
#: A track older than this (s) no longer continues the unseen target (_continue_target).
_JUST_BORN = 1.0


def _assign(pairs: list[tuple[float, int, int]]) -> list[tuple[int, int]]:
    """Global nearest neighbour over the allowed (cost, row, column) pairs: (row, column)s.

    Without a conflict (no row or column twice) every pair stands; else the
    least-cost one-to-one assignment, as `gnn`.
    """
    rows = [i for _, i, _ in pairs]
    cols = [j for _, _, j in pairs]
    if len(set(rows)) == len(pairs) and len(set(cols)) == len(pairs):
        return [(i, j) for _, i, j in pairs]
    row_ids, col_ids = sorted(set(rows)), sorted(set(cols))
    cost = np.full((len(row_ids), len(col_ids)), 0.0)
    allowed = np.zeros_like(cost, dtype=bool)
    for c, i, j in pairs:
        cost[row_ids.index(i), col_ids.index(j)] = c
        allowed[row_ids.index(i), col_ids.index(j)] = True
    r, c = gnn(cost, allowed)
    return [(row_ids[a], col_ids[b]) for a, b in zip(r.tolist(), c.tolist(), strict=True)]


def _turn(angle: float) -> np.ndarray:
    """The 4x4 block rotation by `angle` of a state (x, y, vx, vy): both vectors turned."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, c, -s], [0, 0, s, c]])


class Tracker(PeopleTracker):
    """Multi-person tracker; see the module docstring. Not thread-safe: one caller."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = cfg = config or TrackerConfig()
        self.bank = FilterBank(cfg.accel_sigma)
        self.target = TargetKeeper(
            select_radius=cfg.select_radius,
            reacquire_speed=cfg.reacquire_speed,
            reacquire_radius_max=cfg.reacquire_radius_max,
            lost_timeout=cfg.target_lost_timeout,
            reacquire_min_rate=cfg.reacquire_min_rate,
            companion_radius=cfg.companion_radius,
            companion_speed_diff=cfg.companion_speed_diff,
            companion_radius_max=cfg.companion_radius_max,
            appearance_radius_max=cfg.appearance_radius_max,
        )
        self.choices = ChoiceFilter()
        self.looks = Looks(cfg.appearance_alpha, cfg.appearance_min_count)
        self._half_fov = math.radians(cfg.rgbd_fov_deg) / 2
        self._laser_r = np.eye(2) * cfg.laser_sigma**2
        self._seq = 0
        #: Counters of what happened, for the service's stats and the tests.
        self.stats: dict[str, int] = {}
        self.reset()

    # -- state -----------------------------------------------------------

    def reset(self) -> None:
        """Forget every track and the target: a new episode."""
        self.bank.clear()
        self.table = np.zeros((0, _COLUMNS))
        self._next_id = 1
        self._stamp: float | None = None
        self._pose = Pose2D(0.0, 0.0, 0.0)
        # Range and bearing of the tracks at the frame's start (robot frame, predicted).
        self._range = np.zeros(0)
        self._bearing = np.zeros(0)
        # Confirmed tracks deleted lately, kept to be continued (see _relink): a row
        # each of id, where last seen, velocity, when last seen, when first seen.
        self._graveyard = np.zeros((0, 7))
        # The buried tracks' looks (a row each, as the graveyard's) and how many seen.
        self._grave_looks = np.zeros((0, 0))
        self._grave_count = np.zeros(0)
        # How the target looks (the running mean of its track's looks while they are
        # known): kept while it is searched for, to tell who is and is not the target.
        self._template: np.ndarray | None = None
        self._merge_due = False
        self.looks.clear()
        self.target.reset()
        self.choices.reset()

    def _count(self, name: str, n: int = 1) -> None:
        if n:
            self.stats[name] = self.stats.get(name, 0) + n

    def __len__(self) -> int:
        return len(self.table)

    @property
    def ids(self) -> np.ndarray:
        return self.table[:, ID].astype(np.int64)

    @property
    def target_reason(self) -> str:
        """Why the target is its current track (TargetKeeper.reason)."""
        return self.target.reason

    @property
    def confirmed(self) -> np.ndarray:
        return self.table[:, CONFIRMED] > 0

    def _view(self) -> TrackView:
        t, x = self.table, self.bank.x
        cfg = self.config
        if self._template is None:
            unlike = alike = np.zeros(len(t), dtype=bool)
        else:
            far = self.looks.to_vector(self._template)
            unlike = far > cfg.appearance_gate
            alike = far <= cfg.appearance_match
        return TrackView(
            self.ids,
            x[:, :2],
            x[:, 2:],
            t[:, CONFIRMED] > 0,
            t[:, BORN],
            t[:, RATE],
            t[:, SEEN_X : SEEN_Y + 1],
            (t[:, HIT] > 0) & (t[:, PREV_GAP] >= self.config.relink_min_gap),
            t[:, LAST_HIT] - t[:, PREV_GAP],
            unlike,
            alike,
        )

    def _target_row(self) -> np.ndarray:
        target = self.target.target_id
        return self.table[:, ID] == (-1.0 if target is None else float(target))

    # -- one frame ---------------------------------------------------------

    def update(self, stamp: float, pose: Pose2D, scans: Sequence[Detections]) -> None:
        """Predict to `stamp` and apply each scan (sequential updates); manage tracks."""
        if self._stamp is not None and stamp < self._stamp:
            # The caller keeps frames in order; a clock that went back is a new run.
            log.debug("stamp went back from %.3f to %.3f: resetting", self._stamp, stamp)
            self._count("resets_clock")
            self.reset()
        dt = 0.0 if self._stamp is None else stamp - self._stamp
        self._stamp = stamp
        self._pose = pose
        self.bank.predict(dt)
        self.table[:, HIT : LOOKS_RGBD + 1] = 0.0
        self._merge_due = False
        self.table[:, NEAR_RGBD] = 0.0
        self._geometry(pose)
        for scan in scans:
            self._scan(scan, pose, stamp)
        if len(self.table):
            self._manage(stamp)
            if self._merge_due:
                self._merge()
            self._continue_target(stamp)
            self._check_target_looks(stamp)
        if self.target.searching:
            point = self.target.companionless(stamp)
            if point is not None and len(self.table):
                c, s = math.cos(pose.theta), math.sin(pose.theta)
                dx, dy = point[0] - pose.x, point[1] - pose.y
                occluder = self._occluder(c * dx + s * dy, c * dy - s * dx, pose)
                if occluder is not None:
                    self.target.accompany(occluder, self._view())
            self.target.resolve(stamp, self._view())
        elif self.target.on_probation and len(self.table):
            before = self.target.unbound
            self.target.review(stamp, self._view())
            self._count("target_unbound", self.target.unbound - before)
        self._learn_template()

    def _learn_template(self) -> None:
        """The target's looks, from its track while they are known (kept while it is lost).

        Not from a binding on trial (TargetKeeper.review): it may be a passer-by.
        """
        if self.target.on_probation:
            return
        target = self._target_row()
        if target.any():
            i = int(np.flatnonzero(target)[0])
            if self.looks.known()[i] and self.table[i, CONFIRMED]:
                self._template = self.looks.mean[i].copy()

    def _check_target_looks(self, stamp: float) -> None:
        """The target's track is on someone else: its person has looked otherwise for
        `appearance_conflicts` camera frames in a row (a laser-only track can drift onto
        a passer-by, whom the camera then sees where the track is). The track goes on
        as that person's, under a new id, and the target is searched for, by its looks
        and where it may have gone (TargetKeeper.released)."""
        cfg, t = self.config, self.table
        target = self._target_row()
        if not target.any():
            return
        i = int(np.flatnonzero(target)[0])
        if t[i, CONFLICTS] < cfg.appearance_conflicts:
            return
        if self.looks.count[i] < cfg.appearance_release_count:
            t[i, CONFLICTS] = 0.0  # its looks are not known well enough to overrule position
            return
        old = int(t[i, ID])
        t[i, ID] = self._next_id
        t[i, CONFLICTS] = 0.0
        self._next_id += 1
        self.looks.forget(i)
        self._count("target_released")
        self.target.released(old, i, stamp, self._view())

    def _geometry(self, pose: Pose2D) -> None:
        """Which sensor looks at each track, from its predicted position in the robot frame."""
        cfg, t = self.config, self.table
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        robot = (self.bank.x[:, :2] - (pose.x, pose.y)) @ np.array([[c, -s], [s, c]])
        rx, ry = robot[:, 0], robot[:, 1]
        self._range = d = np.hypot(rx, ry)
        self._bearing = phi = np.arctan2(ry, rx)
        lo, hi = cfg.laser_range
        t[:, LOOKS_LASER] = (d >= lo) & (d <= hi)
        lo, hi = cfg.rgbd_range
        bearing = np.abs(phi)
        t[:, LOOKS_RGBD] = (d >= lo) & (d <= hi) & (bearing <= self._half_fov)
        g = cfg.gate_distance
        t[:, NEAR_RGBD] = (
            (d >= lo - g) & (d <= hi + g) & (bearing <= self._half_fov + g / np.maximum(d, g))
        )

    def _hidden(self, rows: list[int]) -> list[int]:
        """Which of the tracks `rows` nearer confirmed tracks hide (summed overlap >= fraction).

        Only asked for tracks a sensor missed: a miss behind someone is excused.
        Positions are the frame's predicted ones (`_geometry`).
        """
        k = np.array(rows)
        hidden = self._hidden_at(self._range[k], self._bearing[k], k)
        return k[hidden].tolist()

    def _hidden_at(self, d: np.ndarray, phi: np.ndarray, skip: np.ndarray) -> np.ndarray:
        """Whether people at ranges `d`, bearings `phi` (robot frame) are hidden behind
        the frame's confirmed tracks (but row `skip[i]` for point i, its own; -1: none)."""
        cfg = self.config
        od, ophi = self._range, self._bearing
        occluder = self.table[: len(od), CONFIRMED] > 0
        r = cfg.person_radius
        if len(d) * len(od) <= _SMALL:
            return self._hidden_small(d, phi, skip, occluder)
        # Angular half-widths, bearing gaps, and the overlap of target i's extent with
        # occluder j's: both half-widths less the gap, at most either full width.
        half = np.arcsin(np.minimum(r / np.maximum(d, 1e-6), 1.0))
        ohalf = np.arcsin(np.minimum(r / np.maximum(od, 1e-6), 1.0))
        gap = np.abs(ophi[None, :] - phi[:, None])
        gap = np.minimum(gap, 2 * math.pi - gap)
        overlap = np.minimum(half[:, None] + ohalf[None, :] - gap, 2 * half[:, None])
        overlap = np.minimum(overlap, 2 * ohalf[None, :]).clip(0.0)
        mask = (od[None, :] < d[:, None]) & occluder[None, :]
        own = skip >= 0
        mask[np.flatnonzero(own), skip[own]] = False
        # A sum, not an exact union: overlapping occluders count twice. It decides
        # whether a miss is excused, and then erring towards excusing is right.
        return (overlap * mask).sum(axis=1) >= cfg.occlusion_fraction * 2 * half

    def _hidden_small(
        self, d: np.ndarray, phi: np.ndarray, skip: np.ndarray, occluder: np.ndarray
    ) -> np.ndarray:
        """`_hidden_at` in plain Python, for the usual few points and occluders.

        The same overlap sum, one pair at a time: at these sizes a loop of float
        operations costs less than the dozen numpy calls of the array version.
        """
        r, fraction = self.config.person_radius, self.config.occlusion_fraction
        occluders = [
            (od, ophi, math.asin(min(r / max(od, 1e-6), 1.0)), j)
            for j, (od, ophi, o) in enumerate(
                zip(self._range.tolist(), self._bearing.tolist(), occluder.tolist(), strict=True)
            )
            if o
        ]
        out = []
        for di, pi, own in zip(d.tolist(), phi.tolist(), skip.tolist(), strict=True):
            hi = math.asin(min(r / max(di, 1e-6), 1.0))
            total = 0.0
            for od, ophi, oh, j in occluders:
                if od >= di or j == own:
                    continue
                gap = abs(ophi - pi)
                gap = min(gap, 2 * math.pi - gap)
                total += max(0.0, min(hi + oh - gap, 2 * hi, 2 * oh))
            out.append(total >= fraction * 2 * hi)
        return np.array(out, dtype=bool)

    def _scan(self, scan: Detections, pose: Pose2D, stamp: float) -> None:
        """Associate and apply one sensor's detections; new tentative tracks for the rest."""
        cfg, t = self.config, self.table
        if len(t):
            looks = t[:, _LOOKS.get(scan.sensor, LOOKS_LASER)]
            np.maximum(t[:, EXPECTED], looks, out=t[:, EXPECTED])
        zr, conf = detection_arrays(scan)
        if not len(zr):
            return
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        z = np.dot(zr, np.array([[c, s], [-s, c]]))
        z += np.array([pose.x, pose.y])
        r = self._noise(scan.sensor, zr, pose)
        # The camera's detections can only go to tracks near its view: fewer pairs to test.
        laser = scan.sensor == "laser"
        candidates = None if laser else np.flatnonzero(t[:, NEAR_RGBD])
        n = len(t) if candidates is None else len(candidates)
        descs = descriptors(scan)
        if descs is not None and self.looks.count.any() and descs.shape[1] != self.looks.dims:
            self._count("appearance_bad_length", len(descs))
            descs = None
        # Cosine distances of each candidate's looks to each descriptor (NaN: unknown),
        # and the pairs the looks refuse: that detection is someone else.
        app = None if descs is None else self.looks.distance(self._rows(candidates), descs)
        unlike = None if app is None else app > cfg.appearance_gate
        if n * len(z) <= _SMALL_SCAN:
            self._scan_small(z, zr, r, conf, candidates, stamp, descs, app)
            return
        free = np.ones(len(z), dtype=bool)
        given = np.zeros(len(t), dtype=bool)
        dist2 = None
        if n:
            iso = cfg.laser_sigma**2 if laser else None
            d2, logdet, dist2 = self.bank.mahalanobis(z, r, iso, candidates)
            allowed = ((d2 <= cfg.gate_chi2) | (dist2 <= cfg.gate_min_distance**2)) & (
                dist2 <= cfg.gate_distance**2
            )
            if unlike is not None:
                allowed &= ~unlike
            if allowed.any():
                tentative = t[:, CONFIRMED] == 0 if laser else t[candidates, CONFIRMED] == 0
                cost = d2 + logdet + TENTATIVE_COST * tentative[:, None]
                if app is not None:
                    cost = cost + cfg.appearance_weight * np.nan_to_num(app, nan=0.0)
                rows, cols = gnn(cost, allowed)
                if candidates is not None:
                    rows = candidates[rows]
                if len(rows):
                    if cfg.merge_distance > 0 and not self._merge_due:
                        # Two tracks this near one detection may be one person: check (_merge).
                        near = dist2 < cfg.merge_distance**2
                        self._merge_due = bool((near.sum(axis=0) > 1).any())
                    self.bank.update(rows, z[cols], r[cols])
                    t[rows, HIT] = 1.0
                    t[rows[conf[cols] >= cfg.confirm_min_confidence], GOOD] = 1.0
                    free[cols] = False
                    given[rows] = True
                    if descs is not None:
                        self._learn_looks(rows, descs[cols])
            if unlike is not None:
                right_there = unlike & (dist2 <= cfg.gate_min_distance**2)
                self._conflicts(self._rows(candidates), right_there, given)
        if free.any():
            if dist2 is not None and cfg.birth_exclusion > 0:
                # A leftover this close to a track (as predicted) is a second echo of it,
                # unless the track's looks say it is someone else.
                near = dist2 < cfg.birth_exclusion**2
                if unlike is not None:
                    near &= ~unlike
                echo = free & near.any(axis=0)
                if echo.any():
                    self._count("echoes", int(echo.sum()))
                    free &= ~echo
            if free.any():
                self._births(np.flatnonzero(free), z, zr, r, conf, stamp, descs)

    def _learn_looks(self, rows: np.ndarray, descs: np.ndarray) -> None:
        """Tracks `rows` were given camera detections with `descs`: learn their looks, but
        not from a person partly behind a nearer track (the camera's crop then holds some
        of the person in front: their looks would be learnt as this one's)."""
        n0 = len(self._range)
        clear = np.ones(len(rows), dtype=bool)
        if n0 > 1:
            r = self.config.person_radius
            confirmed = self.table[:n0, CONFIRMED] > 0
            for k, i in enumerate(rows.tolist()):
                if i >= n0:
                    continue
                d, phi = self._range[i], self._bearing[i]
                gap = np.abs((self._bearing - phi + math.pi) % (2 * math.pi) - math.pi)
                reach = np.arcsin(np.minimum(r / np.maximum(self._range, r), 1.0))
                reach += math.asin(min(r / max(d, r), 1.0))
                front = confirmed & (self._range < d) & (gap < reach)
                front[i] = False
                clear[k] = not front.any()
        if clear.any():
            self.looks.observe(rows[clear], descs[clear])
        self._count("appearance_skipped_hidden", int((~clear).sum()))

    def _rows(self, candidates: np.ndarray | None) -> np.ndarray:
        return np.arange(len(self.table)) if candidates is None else candidates

    def _conflicts(self, rows: np.ndarray, refused: np.ndarray, given: np.ndarray) -> None:
        """Count, per track of `rows`, camera frames in a row whose detection right at it
        its looks refused (`refused`, rows × detections) while it was given none."""
        t = self.table
        hit = given[rows]
        clash = refused.any(axis=1) & ~hit
        t[rows[clash], CONFLICTS] += 1.0
        self._count("appearance_conflicts", int(clash.sum()))
        t[rows[hit], CONFLICTS] = 0.0

    def _scan_small(
        self,
        z: np.ndarray,
        zr: np.ndarray,
        r: np.ndarray,
        conf: np.ndarray,
        candidates: np.ndarray | None,
        stamp: float,
        descs: np.ndarray | None = None,
        app: np.ndarray | None = None,
    ) -> None:
        """`_scan`'s association for a handful of pairs, one pair at a time in plain Python.

        The same gate, cost and global nearest neighbour (`_scan`, with the same
        echo and merge checks): a camera frame with a person or two in view, or a
        small scene, is cheaper as a loop of float operations than as the array
        version's few dozen numpy calls. The tests check that both agree.
        """
        cfg, t = self.config, self.table
        rows = list(range(len(t))) if candidates is None else candidates.tolist()
        x = self.bank.x.tolist()
        p = self.bank.P[:, :2, :2].reshape(-1, 4).tolist()
        tentative = (t[:, CONFIRMED] == 0).tolist()
        zs, rs = z.tolist(), r.reshape(-1, 4).tolist()
        gate2, min2 = cfg.gate_distance**2, cfg.gate_min_distance**2
        merge2, echo2 = cfg.merge_distance**2, cfg.birth_exclusion**2
        near = [0] * len(zs)
        echo = [False] * len(zs)
        pairs: list[tuple[float, int, int]] = []  # (cost, row, detection)
        # Cosine distances of looks (NaN: unknown, so no say), row by row of `rows`.
        looks = None if app is None else app.tolist()
        gate_app, weight = cfg.appearance_gate, cfg.appearance_weight
        clashes: list[int] = []  # rows a detection right at them was refused by looks
        for k, i in enumerate(rows):
            xi, yi = x[i][0], x[i][1]
            p00, p01, _, p11 = p[i]
            penalty = TENTATIVE_COST if tentative[i] else 0.0
            seen = None if looks is None else looks[k]
            for j, ((zx, zy), (r00, r01, _, r11)) in enumerate(zip(zs, rs, strict=True)):
                dx, dy = zx - xi, zy - yi
                dist2 = dx * dx + dy * dy
                near[j] += dist2 < merge2
                far = 0.0 if seen is None else seen[j]
                if far > gate_app:  # NaN compares false: unknown looks refuse nothing
                    if dist2 <= min2:
                        clashes.append(i)
                    continue
                echo[j] = echo[j] or dist2 < echo2
                if dist2 > gate2:
                    continue
                a, b, d = p00 + r00, p01 + r01, p11 + r11
                det = a * d - b * b
                d2 = (d * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
                if d2 <= cfg.gate_chi2 or dist2 <= min2:
                    cost = d2 + math.log(det) + penalty
                    if far == far:  # not NaN
                        cost += weight * far
                    pairs.append((cost, i, j))
        matched = _assign(pairs)
        if matched:
            if cfg.merge_distance > 0 and any(k > 1 for k in near):
                self._merge_due = True
            rows_m = np.array([i for i, _ in matched])
            cols_m = np.array([j for _, j in matched])
            self.bank.update(rows_m, z[cols_m], r[cols_m])
            good = conf[cols_m] >= cfg.confirm_min_confidence
            t[rows_m, HIT] = 1.0
            t[rows_m[good], GOOD] = 1.0
            if descs is not None:
                self._learn_looks(rows_m, descs[cols_m])
        if looks is not None:
            given = np.zeros(len(t), dtype=bool)
            given[[i for i, _ in matched]] = True
            refused = np.zeros((len(t), 1), dtype=bool)
            refused[clashes] = True
            self._conflicts(np.array(rows, dtype=np.intp), refused[rows], given)
        taken = {j for _, j in matched}
        free = [j for j in range(len(zs)) if j not in taken]
        if cfg.birth_exclusion > 0 and rows:
            echoes = [j for j in free if echo[j]]
            if echoes:
                self._count("echoes", len(echoes))
                free = [j for j in free if not echo[j]]
        if free:
            self._births(np.array(free), z, zr, r, conf, stamp, descs)

    def _births(
        self,
        free: np.ndarray,
        z: np.ndarray,
        zr: np.ndarray,
        r: np.ndarray,
        conf: np.ndarray,
        stamp: float,
        descs: np.ndarray | None = None,
    ) -> None:
        """New tentative tracks at the detections left over (`free`), one per new person."""
        cfg = self.config
        if len(free) > 1 and cfg.birth_exclusion > 0:
            # Two leftovers on one new person: the more confident one starts it.
            kept: list[int] = []
            for j in free[np.argsort(-conf[free], kind="stable")].tolist():
                if all(math.dist(z[j], z[i]) >= cfg.birth_exclusion for i in kept):
                    kept.append(j)
                else:
                    self._count("echoes")
            free = np.array(sorted(kept), dtype=np.intp)
        k = len(free)
        if not k:
            return
        self.bank.add(z[free], r[free], cfg.init_speed_sigma)
        rows = np.zeros((k, _COLUMNS))
        rows[:, ID] = np.arange(self._next_id, self._next_id + k)
        rows[:, BORN] = rows[:, LAST_HIT] = stamp
        rows[:, BORN_X : BORN_Y + 1] = z[free]
        # An even prior: hits soon raise a person's rate, misses sink a leg's.
        rows[:, RATE] = 0.5
        # Just seen: in view of this sensor (the next scan of the frame tests its own view).
        rows[:, HIT] = rows[:, EXPECTED] = rows[:, LOOKS_LASER] = rows[:, LOOKS_RGBD] = 1.0
        rows[:, NEAR_RGBD] = 1.0
        rows[:, GOOD] = conf[free] >= cfg.confirm_min_confidence
        self.table = np.concatenate([self.table, rows])
        if descs is None:
            self.looks.grow(k)
        else:
            self.looks.add(descs[free])
        self._next_id += k
        self._count("births", k)

    def _noise(self, sensor: str, zr: np.ndarray, pose: Pose2D) -> np.ndarray:
        """(k, 2, 2) measurement covariances in the odom frame, by sensor."""
        cfg = self.config
        if sensor == "laser":
            r = np.empty((len(zr), 2, 2))
            r[:] = self._laser_r
            return r
        # RGB-D: σ along the ray grows with depth², across it stays small. The camera
        # sees a few people at a time: plain Python is cheaper than numpy here.
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        base, quad = cfg.rgbd_sigma_base, cfg.rgbd_sigma_quad
        lat2 = base * base
        out = []
        for x, y in zr.tolist():
            d2 = x * x + y * y
            rad2 = (base + quad * d2) ** 2
            d = math.sqrt(d2) or 1e-6
            # The ray's direction in the odom frame: the robot-frame one, turned by theta.
            ux, uy = (c * x - s * y) / d, (s * x + c * y) / d
            off = (rad2 - lat2) * ux * uy
            out.append(
                ((rad2 * ux * ux + lat2 * uy * uy, off), (off, rad2 * uy * uy + lat2 * ux * ux))
            )
        return np.array(out)

    def _manage(self, stamp: float) -> None:
        """Hits and misses into each track's record; confirm, continue and delete tracks.

        A loop over rows in plain Python: per-track bookkeeping is a few dozen
        scalar operations, cheaper than as many numpy calls at room-scale sizes.
        """
        cfg = self.config
        rows = self.table.tolist()
        x = self.bank.x.tolist()
        n0 = len(self._range)
        target = -1.0 if self.target.target_id is None else float(self.target.target_id)
        born_before = stamp - cfg.mature_age
        missed = [
            i
            for i in range(n0)
            if rows[i][EXPECTED]
            and not rows[i][HIT]
            and rows[i][CONFIRMED]
            and (rows[i][BORN] <= born_before or rows[i][ID] == target)
        ]
        if missed and n0 > 1:
            # A sensor looked and did not see a person: not a miss if someone nearer hides
            # them. Asked for mature tracks and the target, the ones that are allowed to
            # outlast an occlusion; a young track's misses stand (and if it was a person,
            # it is continued under its id when they reappear, see _relink).
            for i in self._hidden(missed):
                rows[i][EXPECTED] = 0.0
        alpha = cfg.detection_rate_alpha
        newly: list[int] = []
        gone: list[int] = []
        for i, row in enumerate(rows):
            row[FRAMES] += 1
            row[GOOD_HITS] += row[GOOD]
            if row[HIT]:
                row[MISSES] = 0.0
                row[PREV_GAP] = math.inf if row[FRAMES] == 1 else stamp - row[LAST_HIT]
                row[LAST_HIT] = stamp
                row[SEEN_X], row[SEEN_Y] = x[i][0], x[i][1]
            else:
                row[MISSES] += row[EXPECTED]
            if row[EXPECTED]:
                row[RATE] += alpha * (row[GOOD] - row[RATE])
            if not row[CONFIRMED]:
                if row[GOOD_HITS] >= cfg.confirm_hits:
                    row[CONFIRMED] = 1.0
                    newly.append(i)
                elif row[MISSES] >= cfg.tentative_max_misses or row[FRAMES] >= cfg.confirm_window:
                    gone.append(i)
        self.table[:] = rows
        absorbed: list[int] = []
        if newly:
            new = np.array(newly)
            self.target.confirmed(self.table[new, ID].astype(np.int64))
            self._count("confirmed", len(newly))
            absorbed = self._relink(new, stamp)
        self._count("deleted_tentative", len(gone))
        # Confirmed tracks: mature ones and the target are allowed longer unseen.
        rows = self.table.tolist()
        target = -1.0 if self.target.target_id is None else float(self.target.target_id)
        variance = (self.bank.P[:, 0, 0] + self.bank.P[:, 1, 1]).tolist()
        max_variance = cfg.max_position_sigma**2
        deleted = []
        for i, row in enumerate(rows):
            if not row[CONFIRMED] or i in absorbed:
                continue
            if row[ID] == target:
                allowed, coast = cfg.target_max_misses, cfg.target_max_coast
                min_rate = cfg.target_min_detection_rate
            elif stamp - row[BORN] >= cfg.mature_age:
                allowed, coast = cfg.max_misses_mature, cfg.max_coast_mature
                min_rate = cfg.min_detection_rate
            else:
                allowed, coast, min_rate = cfg.max_misses, cfg.max_coast, cfg.min_detection_rate
            if (
                row[MISSES] >= allowed
                or row[RATE] < min_rate
                or stamp - row[LAST_HIT] > coast
                or variance[i] > max_variance
            ):
                deleted.append(i)
        if deleted:
            self._count("deleted", len(deleted))
            self._bury(np.array(deleted), stamp)
        for i in gone + deleted:
            if rows[i][ID] == target:
                # A tentative target that dies was not the person: the search goes on.
                self.target.deleted(i, rows[i][LAST_HIT], self._view())
        if gone or absorbed or deleted:
            keep = np.ones(len(rows), dtype=bool)
            keep[gone + absorbed + deleted] = False
            self._keep(keep)

    def _relink(self, new_rows: np.ndarray, stamp: float) -> list[int]:
        """Newly confirmed tracks that continue a confirmed track lost from sight.

        A person who comes back after an occlusion the filter could not bridge
        (they stopped or turned while hidden, so its prediction went astray)
        starts a new track; if it is confirmed where the lost track's person
        could have walked to since last seen (as for the target, see target.py),
        the old track takes over its filter and keeps its id. Returns the rows
        of the new tracks so absorbed, to be deleted.
        """
        cfg, t, x = self.config, self.table, self.bank.x
        absorbed: list[int] = []
        gap = stamp - t[:, LAST_HIT]
        lost = (t[:, CONFIRMED] > 0) & (t[:, HIT] == 0) & (gap >= cfg.relink_min_gap)
        lost[new_rows] = False
        graves = self._graveyard
        if len(graves):
            young = stamp - graves[:, 5] <= cfg.relink_max_age
            graves = self._graveyard = graves[young]
            self._grave_looks = self._grave_looks[young]
            self._grave_count = self._grave_count[young]
        if not lost.any() and not len(graves):
            return absorbed
        # Where each lost track's person could be now, and how far they could have gone.
        gap = np.concatenate([gap, stamp - graves[:, 5]])
        carry = np.minimum(gap, cfg.relink_carry)
        cx = np.concatenate([t[:, SEEN_X] + x[:, 2] * carry[: len(t)], graves[:, 1]])
        cy = np.concatenate([t[:, SEEN_Y] + x[:, 3] * carry[: len(t)], graves[:, 2]])
        cx[len(t) :] += graves[:, 3] * carry[len(t) :]
        cy[len(t) :] += graves[:, 4] * carry[len(t) :]
        radius = np.minimum(cfg.select_radius + cfg.reacquire_speed * gap, cfg.relink_radius_max)
        pool_all = np.concatenate([lost, np.ones(len(graves), dtype=bool)])
        revived: list[int] = []
        for j in new_rows.tolist():
            dist = np.hypot(cx - x[j, 0], cy - x[j, 1])
            pool = pool_all & (dist <= radius) & ~self._unlike_lost(j, len(graves))
            if not pool.any():
                continue
            i = int(np.flatnonzero(pool)[np.argmin(dist[pool])])
            pool_all[i] = False
            if i >= len(t):
                # A track deleted lately: the new one takes its id and its age back.
                grave = graves[i - len(t)]
                new_id, old_id = int(t[j, ID]), int(grave[0])
                t[j, ID], t[j, BORN] = grave[0], grave[6]
                self._revive_looks(j, i - len(t))
                revived.append(i - len(t))
                self.target.merged(new_id, old_id)
                self.target.revived(old_id)
                self._count("revived")
                continue
            self._take_over(i, j, stamp - t[i, LAST_HIT])
            absorbed.append(j)
            self.target.merged(int(t[j, ID]), int(t[i, ID]))
            self._count("relinked")
        if revived:
            # A grave gives its id back once: it is a live track's again.
            keep = np.ones(len(graves), dtype=bool)
            keep[revived] = False
            self._graveyard = graves[keep]
            self._grave_looks = self._grave_looks[keep]
            self._grave_count = self._grave_count[keep]
        return absorbed

    def _unlike_lost(self, j: int, graves: int) -> np.ndarray:
        """Whether new track `j` looks unlike each track (then each grave): not them."""
        cfg = self.config
        out = np.zeros(len(self.table) + graves, dtype=bool)
        out[: len(self.table)] = (
            self.looks.between(j, np.arange(len(self.table))) > cfg.appearance_gate
        )
        if graves and self.looks.known()[j] and self._grave_looks.shape[1] == self.looks.dims:
            far = 1.0 - self._grave_looks @ self.looks.mean[j]
            out[len(self.table) :] = (self._grave_count >= cfg.appearance_min_count) & (
                far > cfg.appearance_gate
            )
        return out

    def _revive_looks(self, j: int, grave: int) -> None:
        """Track `j` is buried track `grave` come back: it takes the grave's looks if its own
        are not known yet."""
        if self._grave_looks.shape[1] != self.looks.dims or not self._grave_count[grave]:
            return
        if self.looks.count[j] < self.looks.min_count:
            self.looks.mean[j] = self._grave_looks[grave]
            self.looks.count[j] = self._grave_count[grave]

    def _continue_target(self, stamp: float) -> None:
        """The unseen target goes on as a track that appeared where the person could be.

        Measured on the robustness grid (tuning seed): the target, hidden behind its
        companion while turning, coasts off on its old velocity; the person comes
        out where a new track starts, and `_relink` only looks when that track is
        confirmed, by when the target had often been unseen just under
        `relink_min_gap` (a stray hit resets it). The target then coasts on until
        deleted, and its id can come back on a bystander. So, every frame the
        target is unseen, a confirmed track born since shortly before the target
        was last seen, with a person's detection rate, where the target could have
        walked to (the `_relink` circle), takes the target's id and the target's
        row takes its filter. Only the target: it is what the policy acts on, and
        one row a frame costs little.
        """
        cfg, t = self.config, self.table
        target = self._target_row()
        if not target.any() or len(t) < 2:
            return
        i = int(np.flatnonzero(target)[0])
        gap = stamp - t[i, LAST_HIT]
        if t[i, CONFIRMED] == 0 or t[i, HIT] > 0 or gap < cfg.relink_min_gap:
            return
        x = self.bank.x
        carry = min(gap, cfg.relink_carry)
        cx, cy = t[i, SEEN_X] + x[i, 2] * carry, t[i, SEEN_Y] + x[i, 3] * carry
        radius = min(cfg.select_radius + cfg.reacquire_speed * gap, cfg.relink_radius_max)
        dist = np.hypot(x[:, 0] - cx, x[:, 1] - cy)
        # Where it appeared, not only where it is: a passer-by born elsewhere who walks
        # past the hidden target's place is not them (it took the target in the group
        # task when only the position counted). And only a track just born: one that
        # was there a while and went untaken is someone else.
        born_dist = np.hypot(t[:, BORN_X] - cx, t[:, BORN_Y] - cy)
        pool = (
            (t[:, CONFIRMED] > 0)
            & (t[:, HIT] > 0)
            & (t[:, BORN] >= t[i, LAST_HIT] - _BORN_MARGIN)
            & (stamp - t[:, BORN] <= _JUST_BORN)
            & (t[:, RATE] >= cfg.reacquire_min_rate)
            & (dist <= radius)
            & (born_dist <= radius)
            & ~(self.looks.between(i, np.arange(len(t))) > cfg.appearance_gate)
        )
        pool[i] = False
        if not pool.any():
            return
        j = int(np.flatnonzero(pool)[np.argmin(dist[pool])])
        self._take_over(i, j, gap)
        self._count("target_continued")
        keep = np.ones(len(t), dtype=bool)
        keep[j] = False
        self._keep(keep)

    def _take_over(self, i: int, j: int, gap: float) -> None:
        """Track `i` (unseen for `gap` s) goes on with track `j`'s filter and this frame's
        record: the same person, seen again. The caller deletes row `j`."""
        t = self.table
        self.bank.x[i] = self.bank.x[j]
        self.bank.P[i] = self.bank.P[j]
        t[i, PREV_GAP] = gap  # seen again after a gap: it appeared
        t[i, LAST_HIT] = t[j, LAST_HIT]
        t[i, SEEN_X : SEEN_Y + 1] = t[j, SEEN_X : SEEN_Y + 1]
        t[i, MISSES] = 0.0
        t[i, RATE] = max(t[i, RATE], t[j, RATE])
        t[i, HIT : LOOKS_RGBD + 1] = t[j, HIT : LOOKS_RGBD + 1]
        self.looks.take(i, j)

    def _bury(self, rows: np.ndarray, stamp: float) -> None:
        """Keep deleted confirmed tracks for a while, to be continued if the person returns."""
        cfg, t = self.config, self.table
        if not len(rows) or cfg.relink_max_age <= 0:
            return
        graves = np.zeros((len(rows), 7))
        graves[:, 0] = t[rows, ID]
        graves[:, 1:3] = t[rows, SEEN_X : SEEN_Y + 1]
        graves[:, 3:5] = self.bank.x[rows, 2:]
        graves[:, 5] = t[rows, LAST_HIT]
        graves[:, 6] = t[rows, BORN]
        self._graveyard = np.concatenate([self._graveyard, graves])[-64:]
        looks = self.looks.mean[rows]
        if self._grave_looks.shape[1] != looks.shape[1]:
            self._grave_looks = np.zeros((len(self._grave_count), looks.shape[1]))
        self._grave_looks = np.concatenate([self._grave_looks, looks])[-64:]
        self._grave_count = np.concatenate([self._grave_count, self.looks.count[rows]])[-64:]

    def _keep(self, mask: np.ndarray) -> None:
        self.bank.keep(mask)
        self.table = self.table[mask]
        self.looks.keep(mask)

    def _merge(self) -> None:
        """Two tracks on one person become one: the target, else confirmed, else older, stays."""
        cfg = self.config
        n = len(self.table)
        if n < 2 or cfg.merge_distance <= 0:
            return
        xy = self.bank.x[:, :2]
        delta = xy[:, None, :] - xy[None, :, :]
        close = np.einsum("ijk,ijk->ij", delta, delta) < cfg.merge_distance**2
        if np.count_nonzero(close) == n:  # only the diagonal
            return
        t = self.table
        keep = np.ones(n, dtype=bool)
        target = self._target_row()

        def rank(k: int) -> tuple[bool, bool, float]:
            return (bool(target[k]), bool(t[k, CONFIRMED]), -float(t[k, BORN]))

        for i, j in np.argwhere(np.triu(close, k=1)).tolist():
            if keep[i] and keep[j]:
                stay, go = (i, j) if rank(i) >= rank(j) else (j, i)
                keep[go] = False
                self.looks.take(stay, go)
                self.target.merged(int(t[go, ID]), int(t[stay, ID]))
                self._count("merged")
        self._keep(keep)

    # -- the pilot's target --------------------------------------------------

    def select(self, selection: TargetSelection, pose: Pose2D) -> None:
        """The pilot's choice: a point in the robot frame at `pose`, a track id, or none.

        A refresh of the choice already taken changes nothing (common.ChoiceFilter).
        """
        if not self.choices.is_new(selection):
            self._count("selection_refreshes")
            return
        self._template = None  # a new choice: whoever it is, their looks are not known yet
        if selection.track_id is not None:
            self.target.select_id(selection.track_id)
        elif selection.x is not None and selection.y is not None:
            c, s = math.cos(pose.theta), math.sin(pose.theta)
            x = pose.x + c * selection.x - s * selection.y
            y = pose.y + s * selection.x + c * selection.y
            occluder = self._occluder(selection.x, selection.y, pose)
            self.target.select_point(x, y, selection.header.stamp, self._view(), occluder)
        else:
            self.target.clear()
        self._count("selections")
        if self._stamp is not None:
            self.target.resolve(self._stamp, self._view())

    def _occluder(self, x: float, y: float, pose: Pose2D) -> int | None:
        """The nearest track in front of robot-frame point (x, y) that hides it, if any."""
        if not len(self.table):
            return None
        r = self.config.person_radius
        d_point = math.hypot(x, y)
        if d_point <= r:
            return None
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        dx, dy = self.bank.x[:, 0] - pose.x, self.bank.x[:, 1] - pose.y
        rx, ry = c * dx + s * dy, -s * dx + c * dy
        d = np.maximum(np.hypot(rx, ry), 1e-6)
        rel = (np.arctan2(ry, rx) - math.atan2(y, x) + math.pi) % (2 * math.pi) - math.pi
        reach = np.arcsin(np.minimum(r / d, 1.0)) + math.asin(r / d_point)
        # Nearer by more than a body: someone in front, not the chosen person.
        hides = (d < d_point - r) & (np.abs(rel) < reach)
        if not hides.any():
            return None
        rows = np.flatnonzero(hides)
        return int(self.table[rows[np.argmin(d[rows])], ID])

    # -- output ------------------------------------------------------------

    def output(self) -> Tracks:
        """The published tracks of the last frame, in the robot frame at its stamp."""
        cfg, t = self.config, self.table
        stamp = 0.0 if self._stamp is None else self._stamp
        header = Header(stamp=stamp, seq=self._seq, frame="base_link")
        self._seq += 1
        if not len(t):
            return Tracks(header=header, tracks=[], target_id=None)
        is_target = self._target_row()
        shown = (t[:, CONFIRMED] > 0) & (
            (stamp - t[:, LAST_HIT] <= cfg.publish_max_gap) | is_target
        )
        if not shown.any():
            return Tracks(header=header, tracks=[], target_id=None)
        # Odom-frame state to the robot frame: positions shifted then turned, velocities
        # turned; one product with the block rotation [[R, 0], [0, R]].
        pose = self._pose
        robot = (self.bank.x[shown] - (pose.x, pose.y, 0.0, 0.0)) @ _turn(-pose.theta).T
        p = self.bank.P[shown]
        confidence = np.exp(-np.sqrt(p[:, 0, 0] + p[:, 1, 1]) / cfg.confidence_scale)
        rows = zip(
            t[shown, ID].astype(np.int64).tolist(),
            robot.tolist(),
            confidence.tolist(),
            (stamp - t[shown, BORN]).tolist(),
            strict=True,
        )
        target = self.target.target_id
        tracks: list[Track] = []
        target_shown = None
        for tid, (x, y, vx, vy), conf, age in rows:
            mine = tid == target
            if mine:
                target_shown = target
            tracks.append(make_track(tid, x, y, vx, vy, conf, max(age, 0.0), mine))
        return Tracks(header=header, tracks=tracks, target_id=target_shown)
