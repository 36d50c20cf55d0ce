"""`telesocial tune-controller`: the hard-coded controller's gains searched in closed loop,
on validation seeds only, from the paper's defaults, into an artifact a spec runs."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest

from evaluation.tune_controller import (
    SPACE,
    objective_value,
    paper_params,
    run_search,
    tune_controller_main,
)
from services.policy.catalog import load_policy, parse_spec
from services.policy.hardcoded import HardcodedConfig
from telesocial.cli import main
from telesocial.provenance import source_revision
from telesocial.seed_sets import SeedSetError


def _ns(tmp_path: Path, **over: object) -> argparse.Namespace:
    args: dict[str, object] = {
        "task": "follow",
        "trials": 3,
        "episodes": 2,
        "seed": 100,
        "perception": "tracker",
        "jobs": 1,
        "max_steps": 60,
        "storage": None,
        "study": None,
        "out": tmp_path / "out",
        "artifact": tmp_path / "hardcoded-tuned-follow",
        "quiet": True,
        "command_line": "telesocial tune-controller --task follow",
    }
    return argparse.Namespace(**(args | over))


def test_a_tiny_search_writes_its_files_and_the_best_config_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ns = _ns(tmp_path)
    assert tune_controller_main(ns) == 0
    summary = capsys.readouterr().out
    result = json.loads((ns.out / "trials.json").read_text())
    assert result["command"] == ns.command_line and result["revision"] and result["date"]
    trials = result["trials"]
    assert [t["number"] for t in trials] == [0, 1, 2]
    # The first trial is the paper's controller, so the search says what it gained.
    assert trials[0]["paper"] and trials[0]["params"] == paper_params()
    assert paper_params() == {"distance": 1.3, "k_rho": 1.0, "k_phi": 1.5}
    assert not any(t["paper"] for t in trials[1:])
    for t in trials:
        assert all(SPACE[k][0] <= v <= SPACE[k][1] for k, v in t["params"].items())
        assert t["objective"] == pytest.approx(
            t["metrics"]["lost"] + 0.05 * t["metrics"]["pair_distance_m"]
        )
    best = min(trials, key=lambda t: t["objective"])
    assert result["best"]["number"] == best["number"]
    assert f"best objective {best['objective']:.4f} vs the paper's" in summary

    readme = (ns.out / "README.md").read_text()
    assert readme.startswith("# Hard-coded controller's gains: follow")
    rows = [line for line in readme.splitlines() if line.startswith("| ") and "---" not in line]
    assert rows[1].startswith(f"| {best['number']}")  # best first, after the header
    assert sum("(paper)" in row for row in rows) == 1

    # The best config runs from its spec, and its manifest says how it was chosen.
    policy = load_policy(parse_spec(f"hardcoded@{ns.artifact}"), tmp_path, "follow")
    assert policy.config == HardcodedConfig(**best["params"])
    manifest = json.loads((ns.artifact / "manifest.json").read_text())
    assert policy.artifact == manifest["content_hash"] and manifest["task"] == "follow"
    assert manifest["command"] == ns.command_line
    assert manifest["source_revision"] == source_revision()
    tuning = manifest["tuning"]
    assert (tuning["seed"], tuning["seed_set"], tuning["episodes"]) == (100, "validation", 2)
    assert tuning["best"]["objective"] == best["objective"]
    assert tuning["paper"]["objective"] == trials[0]["objective"]


def test_a_stored_study_goes_on_where_it_stopped(tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    ns = _ns(tmp_path, task="group", trials=1, max_steps=30, storage=storage, study="s")
    ns.artifact = None
    assert tune_controller_main(ns) == 0
    assert tune_controller_main(ns) == 0
    trials = json.loads((ns.out / "trials.json").read_text())["trials"]
    assert [t["paper"] for t in trials] == [True, False]  # the defaults once, not twice
    assert trials[0]["objective"] == trials[0]["metrics"]["goal_distance_m"]
    assert not (tmp_path / "hardcoded-tuned-follow").exists()


@pytest.mark.parametrize(("seed", "which"), [(5000, "test"), (0, "training"), (1500, "training")])
def test_gains_are_never_chosen_on_test_or_training_seeds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], seed: int, which: str
) -> None:
    with pytest.raises(SeedSetError, match=f"a {which} seed"):
        run_search("follow", trials=1, episodes=1, seed=seed, log=lambda _line: None)
    ns = _ns(tmp_path, seed=seed)
    assert tune_controller_main(ns) == 2
    assert f"seed {seed} is a {which} seed" in capsys.readouterr().err
    assert not ns.out.exists() and not ns.artifact.exists()


def test_the_command_line_refuses_what_it_cannot_tune(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit):
        main(["tune-controller", "--task", "approach", "--out", str(tmp_path)])
    assert "invalid choice" in capsys.readouterr().err
    assert tune_controller_main(_ns(tmp_path, trials=0)) == 2
    assert "--trials >= 1" in capsys.readouterr().err


def test_the_objective_is_the_documented_one() -> None:
    assert objective_value("group", {"goal_distance_m": 0.7}) == 0.7
    follow = objective_value("follow", {"lost": 0.1, "pair_distance_m": 2.0})
    assert follow == pytest.approx(0.2)
    # Lost is the headline: a trial that loses the pair less wins despite a longer distance.
    assert objective_value("follow", {"lost": 0.0, "pair_distance_m": 3.0}) < follow
    assert objective_value("group", {"goal_distance_m": math.nan}) == math.inf


def test_a_minute_cap_ends_the_search_with_the_trials_it_finished(tmp_path: Path) -> None:
    ns = _ns(tmp_path, task="group", trials=50, max_steps=30)
    ns.artifact = None
    ns.max_minutes = 1e-6  # past the cap after the first trial: no second one starts
    assert tune_controller_main(ns) == 0
    trials = json.loads((ns.out / "trials.json").read_text())["trials"]
    assert len(trials) == 1 and trials[0]["paper"] is True
