"""The tracker in the lockstep runner, on the simulated world: quality, determinism, replay.

One seeded episode per task, scored against the truth as `telesocial eval-tracking`
does. The 50-episode acceptance figures come from `python -m evaluation.tracking_eval`.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from evaluation.collect import collect
from evaluation.lockstep import LockstepRunner, make_perception
from evaluation.tracking_eval import evaluate, load_recording, replay
from evaluation.tracking_perception import TrackerPerception
from schemas.mcap_io import McapWriter
from services.perception.tracker import Tracker

#: One full episode (60 s at 10 Hz).
EPISODE = 600


@pytest.mark.parametrize(("task", "seed"), [("group", 11), ("follow", 12)])
def test_one_episode_is_tracked_well_and_better_than_naive(
    task: str, seed: int, tmp_path: Path
) -> None:
    path = tmp_path / f"{task}.mcap"
    collect(task, EPISODE, seed, path, progress=False, perception="tracker")  # type: ignore[arg-type]
    recording = load_recording(path)
    for tick in recording.ticks:
        assert tick.tracks is not None
        ids = [t.id for t in tick.tracks.tracks]
        assert len(ids) == len(set(ids)), (tick.stamp, ids)  # one id, one person
    ours, naive = evaluate(recording, ["recorded", "naive"])
    m, b = ours.metrics, naive.metrics
    print(f"\n{task} seed {seed}: tracker {m}\n  naive {b}")
    assert m["frames"] == EPISODE
    # Looser than the 50-episode acceptance bounds: one episode has luck in it.
    assert m["MOTA"] >= 0.85 and m["IDF1"] >= 0.75 and m["target_accuracy"] >= 0.9
    assert m["MOTA"] > b["MOTA"] and m["IDF1"] > b["IDF1"] and m["MOTP_m"] < b["MOTP_m"]
    assert m["ID_switches"] < b["ID_switches"]


def test_same_seed_same_tracks_and_replay_reproduces_the_run(tmp_path: Path) -> None:
    runs = []
    for name in ("a", "b"):
        path = tmp_path / f"{name}.mcap"
        with McapWriter(path) as writer:
            runner = LockstepRunner("follow", seed=5, perception=TrackerPerception(), writer=writer)
            runner.run(250)
        runs.append(load_recording(path))
    first, second = ([t.tracks for t in r.ticks] for r in runs)
    assert first == second
    assert any(t is not None and t.tracks for t in first)
    # The tracker re-run offline on the recorded sensor frames gives the same tracks.
    assert replay(runs[0].ticks, Tracker()) == first


def test_make_perception_knows_the_trackers_by_name() -> None:
    assert isinstance(make_perception("tracker"), TrackerPerception)
    assert isinstance(make_perception("naive"), TrackerPerception)
    with pytest.raises(ValueError, match="known: ground_truth, tracker, naive"):
        make_perception("oracle")
