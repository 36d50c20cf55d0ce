"""The three seed sets: what each tool accepts, and the ledger of test reads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from telesocial.cli import main
from telesocial.seed_sets import SeedSetError, TestLedger, require, seed_set


def test_every_seed_has_one_set_and_past_seeds_keep_their_meaning() -> None:
    assert seed_set(0) == "training"  # collect's default: the shipped models
    assert seed_set(1000) == seed_set(1999) == "training"  # dagger's rollouts
    assert seed_set(100) == "validation"  # where every past choice was made
    assert seed_set(4242) == "validation"
    assert seed_set(7000) == "test"  # Table I's held-out collection
    assert seed_set(5000) == seed_set(8999) == "test"
    assert seed_set(9000) == "validation"
    with pytest.raises(SeedSetError):
        seed_set(-1)


def test_require_names_the_set_and_the_purpose() -> None:
    assert require(5001, ("test",), "a headline") == "test"
    with pytest.raises(SeedSetError, match="seed 100 is a validation seed, and a headline"):
        require(100, ("test",), "a headline")


def test_ledger_keeps_every_read_and_skips_a_broken_line(tmp_path: Path) -> None:
    ledger = TestLedger(tmp_path / "reads.jsonl")
    first, before = ledger.record(
        5000, tool="trial", task="group", what=["expert"], revision="abc", out="x"
    )
    assert before == []
    with open(ledger.path, "a") as f:
        f.write("{not json\n")
    _, before = ledger.record(
        5000, tool="trial", task="group", what=["expert"], revision="abc", out="y"
    )
    assert before == [first] and ledger.unreadable == 1
    _, other_task = ledger.record(
        5000, tool="trial", task="follow", what=["expert"], revision="abc", out="z"
    )
    assert other_task == []
    with pytest.raises(SeedSetError):
        ledger.record(100, tool="trial", task="group", what=[], revision="", out="")


def _trial(tmp_path: Path, seed: int, *extra: str) -> int:
    return main(
        [
            "trial",
            "--task",
            "group",
            "--policies",
            "expert",
            "--episodes",
            "1",
            "--max-steps",
            "20",
            "--jobs",
            "1",
            "--quiet",
            "--seed",
            str(seed),
            "--ledger",
            str(tmp_path / "reads.jsonl"),
            "--out",
            str(tmp_path / f"t{seed}"),
            *extra,
        ]
    )


def test_trial_says_the_set_refuses_a_headline_off_test_and_flags_a_second_read(
    tmp_path: Path, capsys
) -> None:
    assert _trial(tmp_path, 100, "--headline") == 2
    assert "--headline takes a test seed" in capsys.readouterr().err
    assert _trial(tmp_path, 5) == 2  # a training-set seed, though no policy learned from it
    assert "training set" in capsys.readouterr().err

    assert _trial(tmp_path, 100) == 0
    summary = json.loads((tmp_path / "t100" / "summary.json").read_text())
    assert summary["trial"]["seed_set"] == "validation"
    assert "not a headline result" in (tmp_path / "t100" / "summary.md").read_text()
    assert not (tmp_path / "reads.jsonl").exists()  # validation reads are not counted

    assert _trial(tmp_path, 5000, "--headline") == 0
    first = (tmp_path / "t5000" / "summary.md").read_text()
    assert "read for the first time" in first
    assert _trial(tmp_path, 5000, "--headline") == 0
    again = json.loads((tmp_path / "t5000" / "summary.json").read_text())
    assert len(again["trial"]["earlier_test_reads"]) == 1
    assert "read 1 time(s) before" in (tmp_path / "t5000" / "summary.md").read_text()
    assert len((tmp_path / "reads.jsonl").read_text().splitlines()) == 2


def test_dagger_refuses_to_choose_on_test_seeds_or_roll_out_off_training(tmp_path: Path) -> None:
    from evaluation.dagger import dagger
    from evaluation.trial import TrialError

    common = dict(
        data=[tmp_path / "none.mcap"],
        rounds=1,
        episodes_per_round=1,
        mode="dagger",
        out=tmp_path / "d",
        eval_episodes=1,
        progress=False,
    )
    with pytest.raises(TrialError, match="validation"):
        dagger("group", "dbsoc", eval_seed=5000, rollout_seed=1000, **common)
    with pytest.raises(TrialError, match="training"):
        dagger("group", "dbsoc", eval_seed=100, rollout_seed=300, **common)


def test_training_refuses_files_of_test_seeds(tmp_path: Path) -> None:
    path = tmp_path / "test-seed.mcap"
    args = ["collect", "--task", "group", "--steps", "60", "--seed", "5003", "--quiet"]
    assert main([*args, "--out", str(path)]) == 0
    out = tmp_path / "m"
    code = main(
        ["train", "--policy", "gbr", "--task", "group", "--data", str(path), "--out", str(out)]
    )
    assert code == 2
    assert not (tmp_path / "m").exists()
