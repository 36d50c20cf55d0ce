"""The people tracker on scripted scenes: confirmation, odom frame, clutter, occlusion, target."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pytest

from schemas.codec import decode, encode
from schemas.messages import Detection, Detections, Header, TargetSelection, Tracks
from services.perception.common import Pose2D
from services.perception.config import NaiveConfig, PerceptionServiceConfig, TrackerConfig
from services.perception.naive import NaiveTracker
from services.perception.tracker import Tracker
from telesocial.config import ConfigError, from_dict

DT = 0.1
#: (x, y, confidence) of one detection in the robot frame.
Point = tuple[float, float, float]


def scan(sensor: str, stamp: float, points: Sequence[Point]) -> Detections:
    return Detections(
        header=Header(stamp=stamp),
        sensor=sensor,  # type: ignore[arg-type]
        detections=[Detection(x=x, y=y, confidence=c) for x, y, c in points],
    )


def to_robot(pose: Pose2D, x: float, y: float) -> tuple[float, float]:
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    dx, dy = x - pose.x, y - pose.y
    return c * dx + s * dy, -s * dx + c * dy


class Scene:
    """People as functions of time (odom-frame positions), seen by a noisy laser."""

    def __init__(self, seed: int = 0, sigma: float = 0.05) -> None:
        self.rng = np.random.default_rng(seed)
        self.sigma = sigma

    def laser(
        self, stamp: float, pose: Pose2D, people: Sequence[tuple[float, float]], conf: float = 0.8
    ) -> Detections:
        points = []
        for x, y in people:
            rx, ry = to_robot(pose, x, y)
            nx, ny = self.rng.normal(0.0, self.sigma, 2)
            points.append((rx + nx, ry + ny, conf))
        return scan("laser", stamp, points)


def run(
    tracker: Tracker | NaiveTracker,
    frames: int,
    people: Callable[[float], Sequence[tuple[float, float]]],
    pose: Callable[[float], Pose2D] = lambda t: Pose2D(0.0, 0.0, 0.0),
    seed: int = 0,
    selection: Callable[[float, Pose2D], TargetSelection | None] = lambda t, p: None,
) -> list[Tracks]:
    scene = Scene(seed)
    out = []
    for k in range(frames):
        t = k * DT
        p = pose(t)
        out.append(tracker.step(t, p, [scene.laser(t, p, people(t))], selection(t, p)))
    return out


def test_a_track_is_confirmed_after_n_hits_and_then_published() -> None:
    tracker = Tracker()
    out = run(tracker, 30, lambda t: [(2.0, 0.5)])
    n = tracker.config.confirm_hits
    assert all(not o.tracks for o in out[: n - 1])
    assert all(len(o.tracks) == 1 for o in out[n - 1 :])
    assert len({o.tracks[0].id for o in out[n - 1 :]}) == 1
    # Over the last 2 s the filter's mean error is under the raw detections' (σ 5 cm
    # per axis: a mean radial error of 6.3 cm).
    tail = [o.tracks[0] for o in out[-20:]]
    assert np.mean([math.hypot(x.x - 2.0, x.y - 0.5) for x in tail]) < 0.05 * math.sqrt(math.pi / 2)
    assert math.hypot(np.mean([x.vx for x in tail]), np.mean([x.vy for x in tail])) < 0.1
    last = out[-1].tracks[0]
    assert 0.5 < last.confidence <= 1.0
    assert last.age == pytest.approx(2.9)
    # The wire contract: it encodes and decodes (finite, in range).
    assert decode(encode(out[-1]), Tracks) == out[-1]


def test_state_lives_in_the_odom_frame_a_standing_person_stays_still() -> None:
    # The robot drives a curve; the person stands at (3, 1) in the odom frame.
    def pose(t: float) -> Pose2D:
        return Pose2D(0.5 * t * math.cos(0.15 * t), 0.5 * t * math.sin(0.15 * t), 0.3 * t)

    tracker = Tracker()
    out = run(tracker, 40, lambda t: [(3.0, 1.0)], pose)
    tail = [(k, out[k].tracks[0]) for k in range(20, 40)]
    errors = [math.dist((x.x, x.y), to_robot(pose(k * DT), 3.0, 1.0)) for k, x in tail]
    assert np.mean(errors) < 0.05 * math.sqrt(math.pi / 2)
    # Its ground velocity is zero even though it sweeps across the robot's view.
    vx = np.mean([x.vx for _, x in tail])
    vy = np.mean([x.vy for _, x in tail])
    assert math.hypot(vx, vy) < 0.1
    last = out[-1].tracks[0]
    assert last.rho == pytest.approx(math.hypot(last.x, last.y))
    assert last.phi == pytest.approx(math.atan2(last.y, last.x))


def test_a_walkers_velocity_is_their_ground_velocity_in_the_robot_frame() -> None:
    # Robot facing +y (theta = pi/2) at rest; the person walks along +x at 1 m/s.
    pose = Pose2D(0.0, 0.0, math.pi / 2)
    tracker = Tracker()
    out = run(tracker, 40, lambda t: [(-2.0 + t, 3.0)], lambda t: pose)
    tail = [o.tracks[0] for o in out[-15:]]
    # +x in the odom frame is -y in this robot frame.
    assert np.mean([x.vx for x in tail]) == pytest.approx(0.0, abs=0.1)
    assert np.mean([x.vy for x in tail]) == pytest.approx(-1.0, abs=0.1)
    last = out[-1].tracks[0]
    radial = (last.x * last.vx + last.y * last.vy) / last.rho
    assert last.rho_dot == pytest.approx(radial)
    assert last.phi_dot == pytest.approx((last.x * last.vy - last.y * last.vx) / last.rho**2)


def test_a_furniture_leg_is_not_published_a_person_is() -> None:
    """A leg: seen 30 % of frames scoring ~0.55; a person: 95 %, ~0.75 (the sim's defaults)."""
    rng = np.random.default_rng(3)
    tracker = Tracker()
    leg, person = (1.5, -1.0), (2.5, 1.0)
    leg_shown = person_shown = 0
    frames = 600
    for k in range(frames):
        points = []
        if rng.random() < 0.3:
            points.append(
                (leg[0] + rng.normal(0, 0.02), leg[1] + rng.normal(0, 0.02), rng.normal(0.55, 0.12))
            )
        if rng.random() < 0.95:
            points.append(
                (
                    person[0] + rng.normal(0, 0.05),
                    person[1] + rng.normal(0, 0.05),
                    rng.normal(0.75, 0.12),
                )
            )
        points = [(x, y, min(max(c, 0.0), 1.0)) for x, y, c in points]
        out = tracker.step(k * DT, Pose2D(0, 0, 0), [scan("laser", k * DT, points)])
        for t in out.tracks:
            if math.dist((t.x, t.y), leg) < 0.5:
                leg_shown += 1
            elif math.dist((t.x, t.y), person) < 0.5:
                person_shown += 1
    assert leg_shown <= 0.03 * frames, leg_shown
    assert person_shown >= 0.97 * frames, person_shown
    # The naive baseline has no such defence.
    naive = NaiveTracker()
    rng = np.random.default_rng(3)
    naive_leg = 0
    for k in range(frames):
        points = [(leg[0], leg[1], 0.5)] if rng.random() < 0.3 else []
        out = naive.step(k * DT, Pose2D(0, 0, 0), [scan("laser", k * DT, points)])
        naive_leg += len(out.tracks)
    assert naive_leg > leg_shown


def _crossing(t: float) -> list[tuple[float, float]]:
    """A stands at (4, 0); B walks across in front of them at x = 2, from y = -2 to 2."""
    return [(4.0, 0.0), (2.0, -2.0 + t)]


def _hidden_by_b(a: tuple[float, float], b: tuple[float, float]) -> bool:
    gap = abs(math.atan2(a[1], a[0]) - math.atan2(b[1], b[0]))
    return gap < math.asin(0.25 / math.hypot(*b)) + 0.3 * math.asin(0.25 / math.hypot(*a))


def test_an_occluded_person_keeps_their_id() -> None:
    scene = Scene(4)
    tracker = Tracker()
    ids_a: list[int] = []
    hidden_frames = 0
    for k in range(45):
        t = k * DT
        a, b = _crossing(t)
        people = [b] if _hidden_by_b(a, b) else [a, b]
        hidden_frames += len(people) == 1
        out = tracker.step(t, Pose2D(0, 0, 0), [scene.laser(t, Pose2D(0, 0, 0), people)])
        ids_a += [x.id for x in out.tracks if math.dist((x.x, x.y), a) < 0.5]
    assert hidden_frames >= 3  # the scene does hide A
    assert len(set(ids_a)) == 1, ids_a
    assert tracker.stats.get("births", 0) <= 3


def test_young_tracks_go_sooner_than_mature_ones_when_hidden() -> None:
    """Behind someone a mature track's misses are excused up to its coast limit; a young
    track's are not (the person gets their id back on return, see the absence test)."""
    cfg = TrackerConfig()
    lives = {}
    for seen_for in (0.6, 2.5):
        tracker = Tracker()
        scene = Scene(5)
        alive_after = 0.0
        for k in range(80):
            t = k * DT
            # A stands 4 m ahead; from `seen_for` on, B stands right in front of them.
            people = [(4.0, 0.0), (6.0, 3.0)] if t < seen_for else [(2.0, 0.0), (6.0, 3.0)]
            tracker.step(t, Pose2D(0, 0, 0), [scene.laser(t, Pose2D(0, 0, 0), people)])
            rows = [i for i, x in enumerate(tracker.bank.x) if math.dist(x[:2], (4.0, 0.0)) < 1]
            if rows and t >= seen_for:
                alive_after = t - seen_for + DT
        lives[seen_for] = alive_after
    assert lives[0.6] <= (cfg.max_misses + 1) * DT
    assert cfg.max_coast_mature - 0.15 <= lives[2.5] <= cfg.max_coast_mature + 0.15, lives


def test_two_tracks_on_one_person_are_merged_the_older_stays() -> None:
    tracker = Tracker()
    for k in range(20):
        t = k * DT
        # A second blob 0.45 m off (beyond the echo exclusion) drifts onto the person.
        offset = max(0.45 - 0.05 * max(k - 8, 0), 0.0)
        points = [(2.0, 0.0, 0.8), (2.0, offset, 0.8)] if offset > 0 else [(2.0, 0.0, 0.8)]
        out = tracker.step(t, Pose2D(0, 0, 0), [scan("laser", t, points)])
    assert tracker.stats.get("merged", 0) >= 1
    assert [x.id for x in out.tracks] == [1]


def _select_at(x: float, y: float, when: float = 0.0):
    def selection(t: float, pose: Pose2D) -> TargetSelection | None:
        if abs(t - when) > 1e-9:
            return None
        rx, ry = to_robot(pose, x, y)
        return TargetSelection(header=Header(stamp=t), x=rx, y=ry)

    return selection


def test_the_pilots_point_picks_the_target_and_it_stays_through_occlusion() -> None:
    scene = Scene(6)
    tracker = Tracker()
    marked: list[int | None] = []
    for k in range(45):
        t = k * DT
        a, b = _crossing(t)
        people = [b] if _hidden_by_b(a, b) else [a, b]
        sel = TargetSelection(header=Header(stamp=0.0), x=4.0, y=0.0) if k == 0 else None
        out = tracker.step(t, Pose2D(0, 0, 0), [scene.laser(t, Pose2D(0, 0, 0), people)], sel)
        targets = [x for x in out.tracks if x.is_target]
        assert len(targets) <= 1
        if targets:
            assert out.target_id == targets[0].id
            assert math.dist((targets[0].x, targets[0].y), a) < 0.5
        marked.append(out.target_id)
    n = tracker.config.confirm_hits
    assert None not in marked[n - 1 :]
    assert len(set(marked[n - 1 :])) == 1


def test_a_lost_target_is_reacquired_when_the_person_comes_back() -> None:
    tracker = Tracker()

    def people(t: float) -> list[tuple[float, float]]:
        # Present for 3 s, gone 6 s (longer than any track lives unseen), back.
        return [(3.0, 1.0), (2.0, -2.0)] if not 3.0 <= t < 9.0 else [(2.0, -2.0)]

    out = run(tracker, 120, people, selection=_select_at(3.0, 1.0))
    assert out[25].target_id is not None
    assert out[70].target_id is None  # gone
    back = out[-1]
    targets = [x for x in back.tracks if x.is_target]
    assert len(targets) == 1 and math.dist((targets[0].x, targets[0].y), (3.0, 1.0)) < 0.3


def test_a_person_chosen_while_hidden_is_found_when_they_step_out() -> None:
    """A walking pair in line: the target behind the partner, unseen, then side by side."""
    tracker = Tracker()

    def people(t: float) -> list[tuple[float, float]]:
        partner = (1.2 + 0.8 * t, 0.0)
        if t < 2.0:
            return [partner]  # the target at (2.2 + 0.8 t, 0) is hidden behind them
        return [partner, (2.2 + 0.8 * t - 0.5 * min(t - 2.0, 1.0), 0.6 * min(t - 2.0, 1.0))]

    def pose(t: float) -> Pose2D:
        return Pose2D(0.8 * t, 0.0, 0.0)  # the robot follows at their pace

    sel = _select_at(2.2, 0.0)
    out = run(tracker, 45, people, pose, selection=sel)
    assert all(o.target_id is None for o in out[:15])  # nobody else is taken meanwhile
    last = out[-1]
    targets = [x for x in last.tracks if x.is_target]
    assert len(targets) == 1
    partner = [x for x in last.tracks if not x.is_target]
    assert targets[0].y > 0.3 and partner and abs(partner[0].y) < 0.2


def test_a_tentative_target_that_dies_does_not_end_the_search() -> None:
    tracker = Tracker()
    for k in range(20):
        t = k * DT
        points = []
        if k == 0:
            points.append((3.0, 0.0, 0.5))  # a blip where the pilot clicked, once
        if k >= 5:
            points.append((3.2, 0.1, 0.8))  # the person, from 0.5 s on
        sel = TargetSelection(header=Header(stamp=0.0), x=3.0, y=0.0) if k == 0 else None
        out = tracker.step(t, Pose2D(0, 0, 0), [scan("laser", t, points)], sel)
    assert out.target_id is not None
    assert out.tracks[0].is_target


def test_selection_by_id_and_clearing() -> None:
    tracker = Tracker()
    out = run(tracker, 10, lambda t: [(2.0, 1.0), (2.0, -1.0)])
    right = next(x.id for x in out[-1].tracks if x.y < 0)
    tracker.select(TargetSelection(header=Header(stamp=1.0), track_id=right), Pose2D(0, 0, 0))
    assert tracker.output().target_id == right
    tracker.select(TargetSelection(header=Header(stamp=1.0)), Pose2D(0, 0, 0))
    assert tracker.output().target_id is None


def test_a_clock_that_goes_back_starts_again() -> None:
    tracker = Tracker()
    run(tracker, 10, lambda t: [(2.0, 0.0)])
    assert len(tracker) == 1
    tracker.step(0.0, Pose2D(0, 0, 0), [scan("laser", 0.0, [])])
    assert len(tracker) == 0 and tracker.stats["resets_clock"] == 1


def test_naive_baseline_has_the_same_interface_and_contract() -> None:
    naive = NaiveTracker()
    out = run(naive, 20, lambda t: [(2.0 + 0.5 * t, 0.5)], selection=_select_at(2.0, 0.5))
    last = out[-1]
    assert len(last.tracks) == 1 and last.tracks[0].is_target and last.target_id is not None
    # Its velocity is a raw finite difference: noisy frame to frame, right on average.
    vx = [o.tracks[0].vx for o in out[-10:]]
    vy = [o.tracks[0].vy for o in out[-10:]]
    assert sum(vx) / 10 == pytest.approx(0.5, abs=0.15)
    assert sum(vy) / 10 == pytest.approx(0.0, abs=0.15)
    assert decode(encode(last), Tracks) == last
    naive.reset()
    assert naive.output().tracks == []


@pytest.mark.parametrize(
    ("cls", "data", "path"),
    [
        (TrackerConfig, {"gate_chi2": -1.0}, "gate_chi2"),
        (TrackerConfig, {"confirm_hits": 6, "confirm_window": 5}, "confirm_hits"),
        (TrackerConfig, {"laser_range": [5.0, 1.0]}, "laser_range"),
        (TrackerConfig, {"occlusion_fraction": 1.5}, "occlusion_fraction"),
        (TrackerConfig, {"gate_distanse": 1.0}, "gate_distanse"),
        (NaiveConfig, {"max_misses": -1}, "max_misses"),
        (PerceptionServiceConfig, {"algorithm": "magic"}, "algorithm"),
        (PerceptionServiceConfig, {"sensors": ["sonar"]}, "sensors"),
        (PerceptionServiceConfig, {"tracker": {"max_coast": float("nan")}}, "tracker.max_coast"),
    ],
)
def test_bad_config_names_the_field(cls: type, data: dict, path: str) -> None:
    with pytest.raises(ConfigError) as info:
        from_dict(cls, data)
    assert info.value.path == path


@pytest.mark.parametrize(("away", "same_id"), [(2.5, True), (12.0, False)])
def test_a_person_back_after_an_absence_gets_their_id_back_if_recent(
    away: float, same_id: bool
) -> None:
    tracker = Tracker()
    back = 3.0 + away

    def people(t: float) -> list[tuple[float, float]]:
        return [(3.0, 1.0)] if not 3.0 <= t < back else []

    out = run(tracker, round((back + 2.0) / DT), people)
    first, last = out[25].tracks[0].id, out[-1].tracks[0].id
    assert len(tracker) == 1
    assert (first == last) is same_id
    # While away the track is gone, not shown coasting.
    assert not out[round((3.0 + 1.5) / DT)].tracks


def test_small_scenes_take_the_plain_python_path_with_the_same_result(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """`_scan_small` and the kalman loops are a speed-up only: the tracks must not change."""
    import services.perception.kalman as kalman
    import services.perception.tracker as tracker_module

    def crowd(t: float) -> list[tuple[float, float]]:
        return [
            (2.0 + math.cos(0.5 * t + k), 0.8 * k - 1.5 + 0.5 * math.sin(0.7 * t + 2 * k))
            for k in range(5)
        ]

    outputs = []
    for small in (True, False):
        monkeypatch.setattr(tracker_module, "_SMALL_SCAN", 10**6 if small else 0)
        monkeypatch.setattr(tracker_module, "_SMALL", 10**6 if small else 0)
        monkeypatch.setattr(kalman, "SMALL", 10**6 if small else 0)
        monkeypatch.setattr(kalman, "SMALL_UPDATE", 10**6 if small else 0)
        outputs.append(run(Tracker(), 80, crowd, seed=9, selection=_select_at(3.0, -1.5)))
    for a, b in zip(*outputs, strict=True):
        assert [t.id for t in a.tracks] == [t.id for t in b.tracks]
        assert a.target_id == b.target_id
        for ta, tb in zip(a.tracks, b.tracks, strict=True):
            assert (ta.x, ta.y, ta.vx, ta.vy) == pytest.approx((tb.x, tb.y, tb.vx, tb.vy), abs=1e-9)
    assert sum(len(o.tracks) for o in outputs[0]) > 300


def test_a_deleted_track_gives_its_id_back_once() -> None:
    """Two people showing up where one was lost: one of them gets the id, never both."""
    tracker = Tracker()

    def people(t: float) -> list[tuple[float, float]]:
        if t < 3.0:
            return [(3.0, 1.0)]
        if t < 5.5:
            return []
        return [(3.0, 1.0)] + ([(3.0, 2.0)] if t >= 6.0 else [])

    out = run(tracker, 90, people)
    first = out[25].tracks[0].id
    for tracks in out:
        ids = [x.id for x in tracks.tracks]
        assert len(ids) == len(set(ids)), ids
    assert sorted(x.id for x in out[-1].tracks)[0] == first
    assert len(out[-1].tracks) == 2


@pytest.mark.parametrize("cls", [Tracker, NaiveTracker])
def test_a_refresh_of_the_choice_taken_never_moves_the_target(cls: type) -> None:
    """The pilot republishes its choice each tick (for late joiners); a tracker that took
    it ignores the refresh, even one pointing at somebody else, until it is reset."""
    tracker = cls()
    a, b = (2.0, 1.0), (2.0, -1.0)
    scene = Scene(3)
    pose = Pose2D(0, 0, 0)

    def step(t: float, selection: TargetSelection | None) -> Tracks:
        return tracker.step(t, pose, [scene.laser(t, pose, [a, b])], selection)

    choose_a = TargetSelection(header=Header(stamp=0.0), x=a[0], y=a[1], chosen_at=0.0)
    out = step(0.0, choose_a)
    for k in range(1, 10):
        out = step(k * DT, refreshed(choose_a, k * DT))
    chosen = out.target_id
    assert chosen is not None and _target_xy(out) == pytest.approx(a, abs=0.3)
    # A refresh of the same choice at b's position (a stale or odd one): nothing changes.
    odd = TargetSelection(header=Header(stamp=1.0), x=b[0], y=b[1], chosen_at=0.0)
    assert step(1.0, odd).target_id == chosen
    # A new choice (another chosen_at) moves it.
    new = TargetSelection(header=Header(stamp=1.1), x=b[0], y=b[1], chosen_at=1.1)
    out = step(1.1, new)
    assert out.target_id not in (None, chosen) and _target_xy(out) == pytest.approx(b, abs=0.3)
    # After a reset (a restart), a refresh is a choice again: a late joiner learns it.
    tracker.reset()
    for k in range(12, 20):
        out = step(
            k * DT, TargetSelection(header=Header(stamp=k * DT), x=a[0], y=a[1], chosen_at=0.0)
        )
    assert out.target_id is not None and _target_xy(out) == pytest.approx(a, abs=0.3)


def refreshed(selection: TargetSelection, stamp: float) -> TargetSelection:
    return TargetSelection(
        header=Header(stamp=stamp), x=selection.x, y=selection.y, chosen_at=selection.chosen_at
    )


def _target_xy(out: Tracks) -> tuple[float, float]:
    (target,) = [t for t in out.tracks if t.is_target]
    return target.x, target.y
