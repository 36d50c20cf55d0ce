"""Datasets and artifacts name the commands that made them (issue 8: shipped artifacts
record their `collect` and `train` command lines)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from services.policy.dataset import file_metadata
from services.policy.registry import load_artifact
from telesocial.cli import main
from telesocial.provenance import command_line, source_revision


def test_command_line_quotes_what_a_shell_would_need() -> None:
    assert command_line(["train", "--out", "a b"]) == "telesocial train --out 'a b'"


def test_collect_then_train_record_their_command_lines(tmp_path: Path, capsys) -> None:
    sim = tmp_path / "sim.json"
    sim.write_text(json.dumps({"world": {"duration": {"group": 12.0}}}))
    data = tmp_path / "group.mcap"
    collect_args = ["collect", "--task", "group", "--steps", "480", "--seed", "5"]
    collect_args += ["--config", str(sim), "--out", str(data), "--quiet"]
    assert main(collect_args) == 0
    meta = file_metadata(data)
    assert meta["command"] == shlex.join(["telesocial", *collect_args])
    assert meta["source_revision"] == source_revision()

    gbr = tmp_path / "gbr.json"
    gbr.write_text(json.dumps({"n_estimators": 3}))
    out = tmp_path / "gbr-group"
    train_args = ["train", "--policy", "gbr", "--task", "group", "--data", str(data)]
    train_args += ["--out", str(out), "--config", str(gbr), "--quiet"]
    assert main(train_args) == 0
    capsys.readouterr()

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == shlex.join(["telesocial", *train_args])
    assert manifest["source_revision"] == source_revision()
    (recorded,) = manifest["dataset"]["files"]
    assert recorded["command"] == meta["command"]
    assert recorded["sha256"] and recorded["perception"] == "ground_truth"
    assert load_artifact(out).artifact == manifest["content_hash"]


def test_source_revision_is_empty_outside_a_checkout(tmp_path: Path) -> None:
    assert source_revision(tmp_path) == ""
