"""CLEAR-MOT scoring (evaluation/tracking_eval.py) on hand-made truths; the CLI on real files."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest

from evaluation.collect import collect
from evaluation.tracking_eval import (
    add_eval_tracking_args,
    eval_tracking_main,
    load_recording,
    score,
    visible_people,
)
from schemas.mcap_io import McapWriter
from schemas.messages import Detections, Header, PersonTruth, Pose, SimTruth, Tracks
from services.perception.tracks import make_track
from services.sim.sensors import SensorConfig


def truth(
    stamp: float,
    people: list[tuple[int, float, float]],
    episode: int = 0,
    target: int | None = None,
    robot: tuple[float, float, float] = (5.0, 5.0, 0.0),
) -> SimTruth:
    return SimTruth(
        header=Header(stamp=stamp, frame="world"),
        task="group",
        episode=episode,
        robot=Pose(x=robot[0], y=robot[1], theta=robot[2]),
        people=[PersonTruth(id=i, x=x, y=y, vx=0.5, vy=0.0) for i, x, y in people],
        target_id=target,
    )


def perfect(t: SimTruth, ids: dict[int, int] | None = None, dx: float = 0.0) -> Tracks:
    """Tracks exactly on the visible people (optionally renamed, or shifted by dx)."""
    ids = ids or {}
    tracks = [
        make_track(ids.get(pid, pid), x + dx, y, vx, vy, 1.0, 0.0, pid == t.target_id)
        for pid, (x, y, vx, vy) in visible_people(t, SensorConfig()).items()
    ]
    target = next((tr.id for tr in tracks if tr.is_target), None)
    return Tracks(header=Header(stamp=t.header.stamp), tracks=tracks, target_id=target)


#: Three people ahead of the robot (at 5, 5 facing +x), clear of each other.
PEOPLE = [(1, 7.0, 5.0), (2, 8.0, 6.5), (3, 6.5, 3.0)]


def _steps(n: int = 20, episode: int = 0) -> list[SimTruth]:
    return [truth(0.1 * k, PEOPLE, episode=episode, target=1) for k in range(n)]


def test_perfect_tracks_score_perfectly() -> None:
    truths = _steps()
    result = score("perfect", truths, [perfect(t) for t in truths]).metrics
    assert result["MOTA"] == 1.0 and result["IDF1"] == 1.0
    assert result["MOTP_m"] == 0.0 and result["ID_switches"] == 0
    assert result["target_accuracy"] == 1.0 and result["target_steps"] == 20
    assert result["velocity_rmse_mps"] == pytest.approx(0.0, abs=1e-9)
    assert result["objects"] == 60


def test_id_switches_false_positives_and_misses_count_as_clear_mot_says() -> None:
    truths = _steps()
    swapped = [perfect(t, {1: 2, 2: 1} if k >= 10 else None) for k, t in enumerate(truths)]
    result = score("swap", truths, swapped).metrics
    assert result["ID_switches"] == 2
    assert result["MOTA"] == pytest.approx(1 - 2 / 60, abs=1e-6)
    assert 0.5 < result["IDF1"] < 1.0
    # One false positive per frame, far from everyone; and one person never tracked.
    noisy = []
    for t in truths:
        p = perfect(t)
        extra = make_track(99, -3.0, -3.0, 0.0, 0.0, 1.0, 0.0, False)
        kept = [tr for tr in p.tracks if tr.id != 3]
        noisy.append(Tracks(header=p.header, tracks=[*kept, extra], target_id=p.target_id))
    result = score("noisy", truths, noisy).metrics
    assert result["false_positives"] == 20 and result["misses"] == 20
    assert result["MOTA"] == pytest.approx(1 - 40 / 60, abs=1e-6)  # scores have 6 decimals


def test_distance_is_metres_and_the_gate_is_one_metre() -> None:
    truths = _steps(5)
    near = score("near", truths, [perfect(t, dx=0.4) for t in truths]).metrics
    assert near["MOTP_m"] == pytest.approx(0.4) and near["MOTA"] == 1.0
    far = score("far", truths, [perfect(t, dx=1.2) for t in truths]).metrics
    assert far["misses"] == 15 and far["false_positives"] == 15


def test_target_accuracy_wants_the_mark_on_the_true_target() -> None:
    truths = _steps(10)
    wrong = []
    for t in truths:
        p = perfect(t)
        tracks = [
            make_track(tr.id, tr.x, tr.y, tr.vx, tr.vy, 1.0, 0.0, tr.id == 2) for tr in p.tracks
        ]
        wrong.append(Tracks(header=p.header, tracks=tracks, target_id=2))
    assert score("wrong", truths, wrong).metrics["target_accuracy"] == 0.0
    unmarked = [Tracks(header=p.header, tracks=p.tracks) for p in map(perfect, truths)]
    assert score("none", truths, unmarked).metrics["target_accuracy"] == 0.0
    # Steps where the true target cannot be seen are not scored for it.
    hidden = [truth(0.1 * k, PEOPLE, target=1, robot=(5.0, 5.0, 0.0)) for k in range(3)]
    hidden += [truth(0.3, [(1, 20.0, 5.0), *PEOPLE[1:]], target=1)]  # 15 m away
    result = score("partial", hidden, [perfect(t) for t in hidden]).metrics
    assert result["target_steps"] == 3 and result["target_accuracy"] == 1.0


def test_episodes_are_kept_apart_a_reused_id_is_another_person() -> None:
    truths = _steps(5, episode=0) + _steps(5, episode=1)
    # Track ids restart in each episode too, as a tracker's do after a reset.
    result = score("two", truths, [perfect(t) for t in truths]).metrics
    assert result["ID_switches"] == 0 and result["IDF1"] == 1.0


def test_visible_means_in_a_sensors_range_and_not_hidden() -> None:
    t = truth(
        0.0,
        [
            (1, 7.0, 5.0),  # 2 m ahead
            (2, 9.0, 5.0),  # right behind person 1: hidden
            (3, 3.0, 5.0),  # behind the robot: the laser sees all round
            (4, 14.0, 5.0),  # 9 m: out of the laser's 8 m
        ],
    )
    seen = visible_people(t, SensorConfig())
    assert sorted(seen) == [1, 3]
    x, y, vx, vy = seen[1]
    assert (x, y) == pytest.approx((2.0, 0.0)) and (vx, vy) == pytest.approx((0.5, 0.0))
    # The robot turned left by 90°: the world's +x velocity is -y in its frame.
    turned = visible_people(truth(0.0, [(1, 5.0, 7.0)], robot=(5, 5, math.pi / 2)), SensorConfig())
    assert turned[1] == pytest.approx((2.0, 0.0, 0.0, -0.5))


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    add_eval_tracking_args(parser)
    return eval_tracking_main(parser.parse_args(list(argv)))


def test_ground_truth_tracks_say_why_they_score_false_positives(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "gt.mcap"
    collect("group", 100, 2, path, progress=False, perception="ground_truth")
    assert _cli(str(path), "--perception", "recorded") == 0
    printed = capsys.readouterr().out
    assert "recorded (ground_truth)" in printed
    assert "occluded people included" in printed


def test_cli_scores_a_real_recording_side_by_side(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "group.mcap"
    collect("group", 300, 2, path, progress=False, perception="tracker")
    out_json = tmp_path / "scores.json"
    assert _cli(str(path), "--perception", "recorded,naive,tracker", "--json", str(out_json)) == 0
    printed = capsys.readouterr().out
    assert "| MOTA |" in printed and "recorded (tracker)" in printed
    assert "Scored against: every person a sensor could see" in printed  # says what truth is
    assert "ground-truth perception" not in printed  # that note is for ground-truth tracks
    data = json.loads(out_json.read_text())
    recorded, naive, replayed = data["scores"]
    assert recorded["name"] == "recorded (tracker)"
    # Replaying the tracker on the file gives exactly what the run recorded.
    assert {k: v for k, v in recorded.items() if k != "name"} == {
        k: v for k, v in replayed.items() if k != "name"
    }
    assert recorded["MOTA"] > naive["MOTA"]
    assert recorded["frames"] == 300
    rec = load_recording(path)
    assert rec.metadata["perception"] == "tracker" and len(rec.ticks) == 300


def test_cli_refuses_what_it_cannot_score(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _cli(str(tmp_path / "missing.mcap")) == 2
    no_truth = tmp_path / "no_truth.mcap"
    with McapWriter(no_truth) as writer:
        writer.write("sensors/laser", Detections(header=Header(stamp=1.0), sensor="laser"))
    assert _cli(str(no_truth)) == 2
    assert _cli(str(no_truth), "--perception", "kalman") == 2
    err = capsys.readouterr().err
    assert "no sim/truth" in err and "unknown perception" in err
