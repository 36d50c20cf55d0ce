"""The tracker's use of appearance descriptors, and the search beside a walking companion."""

from __future__ import annotations

import math

import numpy as np

from schemas.messages import Detection, Detections, Header, TargetSelection
from services.perception.appearance import Looks, descriptors
from services.perception.common import Pose2D
from services.perception.tracker import Tracker

DT = 0.1
POSE = Pose2D(0.0, 0.0, 0.0)
# Two people in different clothes (orthogonal unit vectors) and a look between them.
RED = [1.0, 0.0, 0.0, 0.0]
BLUE = [0.0, 1.0, 0.0, 0.0]


def scan(
    sensor: str, stamp: float, points: list[tuple[float, float, list[float] | None]]
) -> Detections:
    return Detections(
        header=Header(stamp=stamp),
        sensor=sensor,  # type: ignore[arg-type]
        detections=[Detection(x=x, y=y, confidence=0.85, appearance=a) for x, y, a in points],
    )


def both(stamp: float, people: list[tuple[float, float, list[float] | None]]) -> list[Detections]:
    """Laser (no looks) and camera (with looks) frames of the same people."""
    return [
        scan("laser", stamp, [(x, y, None) for x, y, _ in people]),
        scan("rgbd", stamp, people),
    ]


def select(x: float, y: float) -> TargetSelection:
    return TargetSelection(header=Header(stamp=0.0), x=x, y=y)


# -- the looks themselves ---------------------------------------------------------


def test_descriptors_are_unit_rows_with_nan_where_a_detection_has_none_or_a_bad_one() -> None:
    frame = scan("rgbd", 0.0, [(1, 0, [2.0, 0.0]), (2, 0, None), (3, 0, [1.0]), (4, 0, [0.0, 0.0])])
    d = descriptors(frame)
    assert d is not None and d.shape == (4, 2)
    assert np.allclose(d[0], [1.0, 0.0])
    assert np.isnan(d[1:]).all()
    assert descriptors(scan("laser", 0.0, [(1, 0, None)])) is None


def test_looks_are_unknown_until_seen_enough_and_follow_a_slow_change() -> None:
    looks = Looks(alpha=0.2, min_count=3)
    looks.grow(1)
    one = np.array([RED])
    assert np.isnan(looks.distance(np.array([0]), one)).all()
    for _ in range(3):
        looks.observe(np.array([0]), one)
    assert looks.known()[0]
    assert looks.distance(np.array([0]), one)[0, 0] < 1e-9
    assert looks.distance(np.array([0]), np.array([BLUE]))[0, 0] > 0.99
    # A light that tints the person: the mean moves towards what is seen now.
    tinted = np.array([[0.8, 0.6, 0.0, 0.0]])
    before = looks.distance(np.array([0]), tinted)[0, 0]
    looks.observe(np.array([0]), tinted)
    assert looks.distance(np.array([0]), tinted)[0, 0] < before


# -- association --------------------------------------------------------------


def test_a_camera_detection_that_looks_like_someone_else_is_not_given_to_the_track() -> None:
    tracker = Tracker()
    for k in range(10):
        tracker.step(k * DT, POSE, both(k * DT, [(2.0, 0.0, RED)]))
    (track,) = tracker.output().tracks
    births = tracker.stats["births"]
    # Someone in blue right where the red person's track is, seen by the camera only.
    t = 10 * DT
    tracker.step(
        t, POSE, [scan("laser", t, [(2.0, 0.0, None)]), scan("rgbd", t, [(2.02, 0.0, BLUE)])]
    )
    assert tracker.stats["appearance_conflicts"] == 1
    assert tracker.stats["births"] == births + 1  # not taken for a second echo of the red one
    row = int(np.flatnonzero(tracker.ids == track.id)[0])
    assert tracker.looks.distance(np.array([row]), np.array([RED]))[0, 0] < 1e-6


def test_the_target_track_on_someone_else_is_released_and_the_target_found_by_its_looks() -> None:
    """The red target slips away unseen while a person in blue steps into its place: the
    laser cannot tell, the camera can. The target leaves the blue person's track; when the
    red person is seen again 2.5 m away (beyond the position-only search), it is them."""
    tracker = Tracker()
    red_id = None
    for k in range(60):
        t = k * DT
        if k < 20:
            people = [(2.0, 0.0, RED)]
        elif k < 40:
            people = [(2.0, 0.0, BLUE)]
        else:
            people = [(2.0, 0.0, BLUE), (2.5, 2.5, RED)]
        out = tracker.step(t, POSE, both(t, people), select(2.0, 0.0) if k == 0 else None)
        if k == 19:
            red_id = out.target_id
        if 25 <= k < 40:
            assert out.target_id != red_id
    assert red_id is not None
    assert tracker.stats["target_released"] == 1
    marked = [x for x in out.tracks if x.is_target]
    assert marked and math.dist((marked[0].x, marked[0].y), (2.5, 2.5)) < 0.3
    assert tracker.target_reason == "reacquired"


def test_without_descriptors_the_target_stays_on_whoever_is_there() -> None:
    """The same scene with no looks on the wire: the tracker decides by position alone."""
    tracker = Tracker()
    ids = set()
    for k in range(40):
        t = k * DT
        out = tracker.step(
            t, POSE, both(t, [(2.0, 0.0, None)]), select(2.0, 0.0) if k == 0 else None
        )
        ids.add(out.target_id)
    assert len(ids - {None}) == 1
    assert "target_released" not in tracker.stats


# -- the search beside a walking companion ------------------------------------


def test_a_passer_by_taken_for_the_hidden_person_is_let_go_and_the_person_found() -> None:
    """A pair walks across the view, the chosen one hidden behind their companion. A
    passer-by comes out right beside the pair and walks off: taken at first (where a hidden
    person would come out), let go once they leave the pair. The hidden person steps out
    behind the companion later, and is the target."""
    tracker = Tracker()
    passer_id = None
    for k in range(70):
        t = k * DT
        companion = (2.0, -1.5 + 0.8 * t)
        people = [(*companion, BLUE)]
        if 15 <= k < 40:  # out from behind the pair, walking away from them fast
            people.append((2.8 + 1.5 * (t - 1.5), companion[1] + 0.3, None))
        if k >= 50:  # the hidden person, one step behind the companion, seen at last
            people.append((3.0, companion[1], RED))
        sel = select(3.0, -1.5) if k == 0 else None
        out = tracker.step(t, POSE, both(t, people), sel)
        if 18 <= k < 25 and out.target_id is not None and passer_id is None:
            passer_id = out.target_id
    assert passer_id is not None, "the passer-by was never taken: the test shows nothing"
    assert tracker.stats.get("target_unbound") == 1
    assert out.target_id not in (None, passer_id)
    marked = next(x for x in out.tracks if x.is_target)
    assert math.dist((marked.x, marked.y), (3.0, -1.5 + 0.8 * 6.9)) < 0.3


def test_who_keeps_pace_with_the_companion_is_taken_but_not_someone_there_from_the_start() -> None:
    """Nobody comes out where the hidden person should be (0.6 m behind the companion);
    after a while the one who walks with the companion, seen first 1.3 m to their side, is
    taken. A walker beside the pair
    since before the pilot chose (so not the hidden person) never is."""
    tracker = Tracker()
    early_id = None
    for k in range(80):
        t = k * DT
        companion = (2.0, -1.5 + 0.8 * t)
        people = [(*companion, None), (1.8, companion[1] + 1.2, None)]  # the early walker
        if k >= 35:
            people.append((2.3, companion[1] - 1.3, None))
        out = tracker.step(t, POSE, both(t, people), select(2.6, -1.5) if k == 0 else None)
        if k == 30:
            early_id = next(x.id for x in out.tracks if abs(x.x - 1.8) < 0.3)
            assert out.target_id is None
        assert early_id is None or out.target_id != early_id
    marked = next(x for x in out.tracks if x.is_target)
    assert math.dist((marked.x, marked.y), (2.3, -1.5 + 0.8 * 7.9 - 1.3)) < 0.3
