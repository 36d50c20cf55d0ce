"""`telesocial trial` and `telesocial dagger` end to end, small: real episodes, real training."""

from __future__ import annotations

import json
from pathlib import Path

from evaluation.trial import bootstrap_ci, training_seeds
from services.policy.dataset import load_dataset
from telesocial.cli import main
from tests.helpers import collect_short_episodes

MODELS = Path(__file__).resolve().parent.parent / "models"


def test_bootstrap_ci_brackets_the_mean() -> None:
    mean, low, high = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 100.0])
    assert low < mean < high and mean == 22.0
    assert bootstrap_ci([5.0]) == (5.0, 5.0, 5.0)
    assert bootstrap_ci([2.0] * 10) == (2.0, 2.0, 2.0)
    assert all(x != x for x in bootstrap_ci([]))  # nan


def test_trial_writes_tables_plots_and_recordings(tmp_path: Path, capsys) -> None:
    out = tmp_path / "trial"
    gbr = f"gbr@{MODELS}/gbr-group"
    code = main(
        [
            "trial",
            "--task",
            "group",
            "--policies",
            f"expert,hardcoded,{gbr}",
            "--episodes",
            "2",
            "--seed",
            "100",
            "--max-steps",
            "40",
            "--out",
            str(out),
            "--record",
            "--jobs",
            "1",
            "--quiet",
        ]
    )
    assert code == 0, capsys.readouterr()
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert sorted({r["driver"] for r in rows}) == ["expert", "gbr", "hardcoded"]
    assert {(r["seed"], r["episode"]) for r in rows} == {(100, 0), (100, 1)}
    summary = json.loads((out / "summary.json").read_text())
    assert {"command", "revision", "date"} <= summary.keys()
    expert = summary["drivers"]["expert"]["metrics"]
    assert expert["social_score"]["ci95"][0] <= expert["social_score"]["mean"]
    assert expert["expert_share"]["mean"] == 1.0
    assert summary["drivers"]["hardcoded"]["metrics"]["expert_share"]["mean"] == 0.0
    assert "| social_score |" in (out / "summary.md").read_text()
    assert (out / "boxplots.png").stat().st_size > 5000
    recordings = sorted((out / "episodes").glob("*.mcap"))
    assert len(recordings) == 6
    # A recorded episode is a demonstration like any other (expert labels on pilot/cmd_vel).
    dataset = load_dataset([out / "episodes" / "gbr-s100-e0000.mcap"])
    assert dataset.steps == 40 and dataset.files[0].seed == "100"


def test_trial_refuses_a_training_seed_and_flags_it_when_allowed(tmp_path: Path, capsys) -> None:
    gbr = f"gbr@{MODELS}/gbr-group"
    manifest = json.loads((MODELS / "gbr-group" / "manifest.json").read_text())
    assert 0 in training_seeds(manifest)
    args = ["trial", "--task", "group", "--policies", gbr, "--episodes", "1", "--seed", "0"]
    args += ["--max-steps", "20", "--out", str(tmp_path / "t"), "--jobs", "1", "--quiet"]
    assert main(args) == 2
    assert "was used for training" in capsys.readouterr().err
    assert main([*args, "--allow-training-seeds"]) == 0
    assert "TRAINING SEED" in capsys.readouterr().out
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert summary["drivers"]["gbr"]["training_seed"] is True


def test_dagger_round_aggregates_rollouts_and_retrains(tmp_path: Path, capsys) -> None:
    from services.policy.train import train_policy
    from services.policy.train_config import TrainConfig

    data = collect_short_episodes(tmp_path / "demo.mcap", "follow", 800, 0, 10.0)
    base = tmp_path / "gbr-base"
    train_policy("gbr", "follow", [data], base, settings=TrainConfig(), log=lambda _: None)
    out = tmp_path / "dagger"
    code = main(
        [
            "dagger",
            "--task",
            "follow",
            "--policy",
            f"gbr@{base}",
            "--data",
            str(data),
            "--rounds",
            "1",
            "--episodes-per-round",
            "2",
            "--eval-episodes",
            "2",
            "--max-steps",
            "80",
            "--mode",
            "dagger",
            "--out",
            str(out),
            "--jobs",
            "1",
            "--quiet",
        ]
    )
    assert code == 0, capsys.readouterr()
    doc = json.loads((out / "dagger.json").read_text())
    assert [h["round"] for h in doc["rounds"]] == [0, 1]
    assert doc["rounds"][1]["rollouts"]["labels"] == 2 * 80  # every visited state labelled
    manifest = json.loads((out / "round1" / "artifact" / "manifest.json").read_text())
    names = [f["name"] for f in manifest["dataset"]["files"]]
    assert names[0] == "demo.mcap" and len(names) == 3  # demonstrations + two rollouts
    assert training_seeds(manifest) == {0, 1000}
    assert (out / "curve.png").stat().st_size > 5000
    assert "| social_score |" in (out / "dagger.md").read_text()


def test_warm_start_goes_on_from_the_given_weights(tmp_path: Path) -> None:
    import numpy as np

    from services.policy.registry import load_artifact
    from services.policy.train import train_policy
    from services.policy.train_config import TrainConfig

    def quiet(_: str) -> None:
        pass

    data = collect_short_episodes(tmp_path / "demo.mcap", "follow", 600, 0, 10.0)
    base = train_policy(
        "lstm", "follow", [data], tmp_path / "base", settings=TrainConfig(epochs=1), log=quiet
    )
    still = TrainConfig(epochs=1, lr=1e-9, warm_start=True)
    warm = train_policy(
        "lstm",
        "follow",
        [data],
        tmp_path / "warm",
        settings=still,
        log=quiet,
        init=load_artifact(tmp_path / "base"),
    )
    fresh = train_policy(
        "lstm", "follow", [data], None, settings=TrainConfig(epochs=1, lr=1e-9, seed=1), log=quiet
    )
    a, b, c = (r.policy.export()[0] for r in (base, warm, fresh))
    assert all(np.allclose(a[k], b[k], atol=1e-6) for k in a)  # went on from base
    assert not all(np.allclose(a[k], c[k], atol=1e-3) for k in a)  # a fresh start does not
    assert warm.manifest["training"]["init_artifact"] == base.manifest["content_hash"]
    assert warm.manifest["training"]["settings"]["warm_start"] is True


def _lstm_base(tmp_path: Path) -> tuple[Path, Path]:
    """Short group demonstrations and an LSTM trained one epoch on them: round 0."""
    from services.policy.train import train_policy
    from services.policy.train_config import TrainConfig

    data = collect_short_episodes(tmp_path / "demo.mcap", "group", 600, 0, 10.0)
    base = tmp_path / "lstm-base"
    train_policy("lstm", "group", [data], base, settings=TrainConfig(epochs=1), log=lambda _: None)
    return data, base


def test_intervention_rounds_learn_from_takeovers_only(tmp_path: Path, capsys) -> None:
    data, base = _lstm_base(tmp_path)
    out = tmp_path / "dagger"
    args = ["dagger", "--task", "group", "--policy", f"lstm@{base}", "--data", str(data)]
    args += ["--rounds", "1", "--episodes-per-round", "2", "--eval-episodes", "1"]
    args += ["--max-steps", "200", "--mode", "intervention", "--warm-start", "--epochs", "2"]
    args += ["--out", str(out), "--jobs", "1", "--quiet"]
    assert main(args) == 0, capsys.readouterr()
    doc = json.loads((out / "dagger.json").read_text())
    rollouts = doc["rounds"][1]["rollouts"]
    assert rollouts["takeovers_per_episode"] > 0
    assert 0 < rollouts["labels"] < 2 * 200  # only what the expert drove
    manifest = json.loads((out / "round1" / "artifact" / "manifest.json").read_text())
    assert manifest["training"]["settings"]["warm_start"] is True


def test_control_rounds_retrain_on_the_demonstrations_alone(tmp_path: Path, capsys) -> None:
    data, base = _lstm_base(tmp_path)
    out = tmp_path / "control"
    args = ["dagger", "--task", "group", "--policy", f"lstm@{base}", "--data", str(data)]
    args += ["--rounds", "1", "--eval-episodes", "1", "--max-steps", "100"]
    args += ["--mode", "control", "--warm-start", "--epochs", "2"]
    args += ["--out", str(out), "--jobs", "1", "--quiet"]
    assert main(args) == 0, capsys.readouterr()
    doc = json.loads((out / "dagger.json").read_text())
    round1 = doc["rounds"][1]
    assert round1["rollouts"] is None and not (out / "round1" / "rollouts").exists()
    assert round1["training"]["epochs"] == 2 and round1["training"]["gradient_steps"] > 0
    manifest = json.loads((out / "round1" / "artifact" / "manifest.json").read_text())
    assert [f["sha256"] for f in manifest["dataset"]["files"]] == [
        f["sha256"] for f in json.loads((base / "manifest.json").read_text())["dataset"]["files"]
    ]  # the same data as round 0: no new data
    assert "no new data" in (out / "dagger.md").read_text()
