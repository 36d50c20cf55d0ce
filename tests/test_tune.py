"""The recipe search (optuna, validation only) and the recipe's knobs in the training loop."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from evaluation.tune import run_study, shipped_params, suggest, tune_main
from services.policy.dataset import Split
from services.policy.nets import RecurrentHead
from services.policy.train_config import TrainConfig
from services.policy.training import _run_epochs, _schedule, loss_scale
from telesocial.config import ConfigError
from tests.helpers import collect_short_episodes


@pytest.fixture(scope="module")
def group_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return collect_short_episodes(
        tmp_path_factory.mktemp("tune") / "group.mcap", "group", 500, 17, 10.0
    )


def test_a_search_never_reads_the_test_episodes(
    group_mcap: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    asked: list[str] = []
    real = Split.episodes

    def spy(self: Split, dataset: object, part: str) -> list[object]:
        asked.append(part)
        return real(self, dataset, part)  # type: ignore[arg-type]

    monkeypatch.setattr(Split, "episodes", spy)
    result = run_study(
        "gbr", "group", [group_mcap], trials=3, minutes_per_trial=0.2, log=lambda _l: None
    )
    assert "test" not in asked and {"train", "val"} <= set(asked)
    assert len(result["trials"]) == 3
    values = [t["val_mse"] for t in result["trials"]]
    assert result["best"]["val_mse"] == min(values)
    assert set(result["best"]["policy_config"]) == {
        "learning_rate",
        "max_depth",
        "subsample",
        "steps",
    }
    # The first trial is the shipped recipe, so the search states what it gained over it.
    first = result["trials"][0]
    assert first["shipped"] and first["params"] == shipped_params("gbr")
    assert not any(t["shipped"] for t in result["trials"][1:])


@pytest.mark.parametrize("policy", ["dbsoc", "lstm", "conv", "gbr"])
def test_the_shipped_recipe_is_inside_the_search_space(policy: str) -> None:
    """Each shipped value is one the search may pick: optuna would reject it otherwise."""
    import optuna

    trial = optuna.trial.FixedTrial(shipped_params(policy))
    train, config = suggest(trial, policy)  # FixedTrial raises on a value out of its space
    assert train.get("lr", 1e-3) == 1e-3 and config  # and the defaults come back out


def test_the_command_writes_files_train_takes(group_mcap: Path, tmp_path: Path) -> None:
    out = tmp_path / "tune"
    ns = argparse.Namespace(
        policy="lstm",
        task="group",
        data=[group_mcap],
        trials=2,
        minutes_per_trial=0.05,
        seed=3,
        storage=f"sqlite:///{tmp_path / 'study.db'}",
        study="s",
        out=out,
        quiet=True,
        command_line="t",
    )
    assert tune_main(ns) == 0
    train_config = yaml.safe_load((out / "best-train-config.yaml").read_text())
    policy_config = yaml.safe_load((out / "best-policy-config.yaml").read_text())
    assert "\n# command: t\n# revision: " in (out / "best-train-config.yaml").read_text()
    from services.policy.registry import create
    from telesocial.config import from_dict, to_dict

    from_dict(TrainConfig, {**to_dict(TrainConfig()), **train_config})  # a valid TrainConfig
    assert create("lstm", **policy_config).name == "lstm"
    assert "| trial | val MSE |" in (out / "README.md").read_text()
    # The study is kept: a second call adds trials to it.
    assert tune_main(ns) == 0
    trials = json.loads((out / "trials.json").read_text())["trials"]
    assert len(trials) == 4
    ns.policy = "hardcoded"
    assert tune_main(ns) == 2


def test_the_recipe_knobs_do_what_they_say() -> None:
    with pytest.raises(ConfigError, match="lr_schedule"):
        TrainConfig(lr_schedule="step")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="weight_decay"):
        TrainConfig(weight_decay=-1.0)
    # Dropout acts while training only: serving is deterministic.
    head = RecurrentHead(3, (8, 8), dropout=0.5)
    x = torch.randn(2, 5, 3)
    head.train()
    assert not torch.equal(head(x)[0], head(x)[0])
    head.eval()
    assert torch.equal(head(x)[0], head(x)[0])
    # Schedules: cosine anneals to ~0 over the epochs, plateau halves on no progress.
    net = torch.nn.Linear(2, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    cosine = _schedule(opt, TrainConfig(lr_schedule="cosine", epochs=4))
    for _ in range(4):
        opt.step()
        cosine.step()
    assert opt.param_groups[0]["lr"] < 1e-6
    assert _schedule(opt, TrainConfig()) is None
    # Standardised outputs divide the loss by the labels' std per output.
    labels = np.array([[0.0, 0.0], [0.2, 2.0], [0.4, 4.0]])
    scale = loss_scale(TrainConfig(standardise_outputs=True), labels)
    assert scale is not None and scale.tolist() == pytest.approx(labels.std(0).tolist())
    assert loss_scale(TrainConfig(), labels) is None


def test_weight_decay_shrinks_unused_weights() -> None:
    """AdamW's decay pulls a weight no loss touches towards zero; plain Adam leaves it."""

    def trained(decay: float) -> float:
        torch.manual_seed(0)
        net = torch.nn.Linear(2, 2)
        with torch.no_grad():
            net.weight.fill_(1.0)
        x = torch.zeros(4, 2)  # zero inputs: the weights get no gradient at all
        y = torch.zeros(4, 2)

        def batches(_rng: np.random.Generator) -> list:
            return [(x, y, torch.ones(4, dtype=torch.bool))]

        settings = TrainConfig(epochs=5, patience=10, lr=0.1, weight_decay=decay)
        falling = iter([5.0, 4.0, 3.0, 2.0, 1.0])  # each epoch best: the last one is kept
        _run_epochs(net, batches, net, lambda: next(falling), settings, lambda _l: None, "t")
        return float(net.weight.detach().abs().mean())

    assert trained(0.0) == pytest.approx(1.0)
    assert trained(0.5) < 0.9
