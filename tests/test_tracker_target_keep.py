"""The unseen target goes on as the track that appears where they came out, not a passer-by."""

from __future__ import annotations

import math

from schemas.messages import Detection, Detections, Header, TargetSelection
from services.perception.common import Pose2D
from services.perception.tracker import Tracker

DT = 0.1
POSE = Pose2D(0.0, 0.0, 0.0)


def laser(stamp: float, points: list[tuple[float, float, float]]) -> Detections:
    return Detections(
        header=Header(stamp=stamp),
        sensor="laser",
        detections=[Detection(x=x, y=y, confidence=c) for x, y, c in points],
    )


def _target(out_tracks: object) -> tuple[float, float] | None:
    marked = [t for t in out_tracks.tracks if t.is_target]  # type: ignore[attr-defined]
    return (marked[0].x, marked[0].y) if marked else None


def test_the_target_goes_on_where_it_came_out_despite_a_stray_hit() -> None:
    """Seen at (3, 0), then 0.7 m on (beyond the gate) with a stray hit on the old place
    in between: `_relink` misses it (the stray hit keeps the gap short), so the target
    would coast on an empty spot; it goes on as the new track, under its own id."""
    tracker = Tracker()
    ids = set()
    for k in range(40):
        t = k * DT
        if k < 20:
            points = [(3.0, 0.0, 0.8)]
        else:
            points = [(3.0, 0.7, 0.8)] + ([(3.0, 0.0, 0.8)] if k == 21 else [])
        sel = TargetSelection(header=Header(stamp=0.0), x=3.0, y=0.0) if k == 0 else None
        out = tracker.step(t, POSE, [laser(t, points)], sel)
        if out.target_id is not None:
            ids.add(out.target_id)
    assert len(ids) == 1
    where = _target(out)
    assert where is not None and math.dist(where, (3.0, 0.7)) < 0.2
    assert tracker.stats.get("target_continued", 0) == 1


def test_a_passer_by_born_elsewhere_does_not_take_the_hidden_target() -> None:
    """The target stops being seen at (3, 0); a walker born 2.5 m away crosses that spot."""
    tracker = Tracker()
    walker_id = None
    for k in range(50):
        t = k * DT
        points = [(3.0, 0.0, 0.8)] if k < 20 else []
        if k >= 20:
            points.append((3.0, 2.5 - 1.0 * (t - 2.0), 0.8))  # 1 m/s towards and past it
        sel = TargetSelection(header=Header(stamp=0.0), x=3.0, y=0.0) if k == 0 else None
        out = tracker.step(t, POSE, [laser(t, points)], sel)
        if k == 25:
            walker_id = next(x.id for x in out.tracks if not x.is_target)
        assert walker_id is None or out.target_id != walker_id
    assert walker_id is not None
    assert tracker.stats.get("target_continued", 0) == 0
