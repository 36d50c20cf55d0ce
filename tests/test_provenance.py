"""Datasets and artifacts name the commands that made them (issue 8: shipped artifacts
record their `collect` and `train` command lines)."""

from __future__ import annotations

import json
import shlex
import subprocess
from pathlib import Path

from services.policy.dataset import file_metadata
from services.policy.registry import load_artifact
from telesocial.cli import main
from telesocial.provenance import command_line, source_revision
from telesocial.seed_sets import seed_set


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


def test_every_shipped_artifact_names_the_commands_that_made_it() -> None:
    """models/: each manifest records the command that made it (`telesocial train`, or a
    correction round of `telesocial dagger`), the source revision, and, per dataset file,
    the `telesocial collect` command (or the dagger run whose rollout it is) and its hash;
    all on tracks the tracker produced, as the paper's were. A config-only artifact (the
    hard-coded controller's tuned gains) records its `telesocial tune-controller` search,
    on a validation seed."""
    models = Path(__file__).resolve().parent.parent / "models"
    manifests = sorted(models.glob("*/manifest.json"))
    assert len(manifests) >= 8
    learned = []
    for path in manifests:
        manifest = json.loads(path.read_text())
        words = shlex.split(manifest["command"])
        # Made from committed code: a revision, and not an edited tree.
        assert manifest["source_revision"] and "dirty" not in manifest["source_revision"], path
        if not manifest["weights"]["arrays"]:
            assert words[:2] == ["telesocial", "tune-controller"], path
            assert words[words.index("--task") + 1] == manifest["task"], path
            assert seed_set(manifest["tuning"]["seed"]) == "validation", path
            assert load_artifact(path.parent).config_dict() == manifest["config"], path
            continue
        learned.append(path)
        assert words[:2] in (["telesocial", "train"], ["telesocial", "dagger"]), path
        policy = words[words.index("--policy") + 1]
        assert policy.partition("@")[0] == manifest["policy"], path
        assert words[words.index("--task") + 1] == manifest["task"], path
        for recorded in manifest["dataset"]["files"]:
            made = shlex.split(recorded["command"])
            assert made[:2] in (["telesocial", "collect"], ["telesocial", "dagger"]), path
            if made[1] == "collect":
                assert made[made.index("--perception") + 1] == "tracker"
            assert recorded["perception"] == "tracker", path
            assert len(recorded["sha256"]) == 64, path
            assert recorded["source_revision"] and "dirty" not in recorded["source_revision"]
        assert len(manifest["dataset"]["hash"]) == 64
    bc = [m for m in learned if "dagger" not in m.parent.name]
    assert len(bc) == 8  # the behaviour-cloned eight of Table I


def test_a_changed_results_file_does_not_make_the_tree_dirty(tmp_path: Path) -> None:
    def git(*args: str) -> None:
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "table.md").write_text("old\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    clean = source_revision(tmp_path)
    assert len(clean) == 12 and "dirty" not in clean
    (tmp_path / "results" / "table.md").write_text("new\n")  # what a results command does
    assert source_revision(tmp_path) == clean
    (tmp_path / "code.py").write_text("x = 2\n")
    assert source_revision(tmp_path) == f"{clean}-dirty"
