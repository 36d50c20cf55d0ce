"""The live stack behaves as the lockstep runner does (evaluation/live_parity.py, shortened).

`telesocial up` runs compose.yaml's services around its embedded router on the group
task; the lockstep runner runs the same libraries for the same sim time. Their
trajectories part ways (a command reaches the base up to a tick later live), so the
check is on what they score: target accuracy within 0.05, every truth frame tracked
(a missing message is a defect, not jitter), and one time base in the live recording.
"""

from __future__ import annotations

from pathlib import Path

from evaluation.live_parity import TARGET_ACCURACY_TOLERANCE, compare_task

SECONDS = 30.0


def test_live_group_scores_as_lockstep_with_one_time_base(tmp_path: Path) -> None:
    result = compare_task("group", 0, SECONDS, tmp_path, quiet=True)
    live, lockstep = result["live"], result["lockstep"]
    assert result["sim_seconds"] >= SECONDS
    # Every tick the sim published was tracked and recorded: nothing lost live.
    assert live["frames"]["tracks"] == live["frames"]["truth"] >= SECONDS * 10
    assert live["rejected"] == {}
    # The clock test: each stamp within one tick of its sim/truth time.
    stamps = result["stamps"]
    assert stamps["messages"] > 10 * SECONDS * 8
    assert stamps["beyond_one_tick"] == 0, stamps["by_topic"]
    for topic in ("base/cmd_vel", "safety/status", "policy/status", "perception/tracks"):
        assert stamps["by_topic"][topic]["messages"] > 0, topic
    accuracy = live["tracking"]["target_accuracy"], lockstep["tracking"]["target_accuracy"]
    assert abs(accuracy[0] - accuracy[1]) <= TARGET_ACCURACY_TOLERANCE, accuracy
    assert min(accuracy) >= 0.9, accuracy
