"""The paper's split (samples at random) beside ours (whole episodes), and GBR off the shelf."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.policy.dataset import Split, load_dataset, make_split, split_windows, window_part
from services.policy.train import evaluate, train_policy
from services.policy.train_config import TrainConfig
from telesocial.config import ConfigError
from tests.helpers import collect_short_episodes


@pytest.fixture(scope="module")
def follow_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """400 real lockstep steps of the follow task in 10 s episodes: 4 episodes."""
    return collect_short_episodes(
        tmp_path_factory.mktemp("windows") / "follow.mcap", "follow", 400, 13, 10.0
    )


def test_a_windows_split_draws_every_step_once_from_the_seed_and_the_key() -> None:
    keys = [f"f.mcap#{i}" for i in range(6)]
    split = split_windows(keys, seed=4)
    assert split.unit == "windows" and split.train == split.val == split.test == tuple(keys)
    masks = window_part(keys[2], 5000, split)
    together = masks["train"].astype(int) + masks["val"] + masks["test"]
    assert (together == 1).all()  # every sample in exactly one part
    assert masks["test"].mean() == pytest.approx(0.2, abs=0.02)
    assert masks["val"].mean() == pytest.approx(0.08, abs=0.015)
    # The draw depends on the seed and the key only.
    again = window_part(keys[2], 5000, split_windows(list(reversed(keys)), seed=4))
    assert all((again[p] == masks[p]).all() for p in masks)
    other = window_part(keys[2], 5000, split_windows(keys, seed=5))
    assert not (other["test"] == masks["test"]).all()
    assert Split.from_dict(split.as_dict()) == split
    # An older manifest, without the unit, reads as a split by episodes.
    old = {k: v for k, v in make_split("episodes", keys).as_dict().items() if k != "unit"}
    assert Split.from_dict(old).unit == "episodes"
    with pytest.raises(ConfigError, match="split"):
        make_split("frames", keys)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="split"):
        TrainConfig(split="frames")  # type: ignore[arg-type]


def test_training_on_windows_labels_only_training_samples(follow_mcap: Path) -> None:
    """A policy trained by windows never sees a test label: set those labels to
    nonsense and the model is the same as with the true ones (the validation labels
    choose the epoch or tree count, by design, so they stay)."""
    dataset = load_dataset([follow_mcap])
    settings = TrainConfig(seed=1, split="windows", epochs=2)
    split = make_split("windows", dataset.keys, seed=1)
    parts = {p: split.episodes(dataset, p) for p in ("train", "val", "test")}
    assert sum(int(e.samples.sum()) for p in parts.values() for e in p) == dataset.steps
    held_out = [e.samples for e in parts["test"]]
    poisoned = [
        e.__class__(e.key, e.source, e.episode, e.stamps, e.tracks, e.actions.copy())
        for e in dataset.episodes
    ]
    for e, out in zip(poisoned, held_out, strict=True):
        e.actions[out] = 9.0  # the val and test labels: far off any real command
    from services.policy.dataset import Dataset

    bad = Dataset(tuple(poisoned), dataset.files, dataset.hash)
    for name, config in (("gbr", {"n_estimators": 5}), ("lstm", {"lstm": [8, 8]})):
        clean = train_policy(
            name, "follow", dataset, None, settings=settings, config=config, log=lambda _l: None
        )
        dirty = train_policy(
            name, "follow", bad, None, settings=settings, config=config, log=lambda _l: None
        )
        train_eps = split.episodes(dataset, "train")
        assert evaluate(clean.policy, train_eps)["mse"] == pytest.approx(
            evaluate(dirty.policy, train_eps)["mse"], rel=0, abs=1e-9
        )
        assert dirty.metrics["test"]["mse"] > 10  # scored on the poisoned labels
        assert clean.manifest["split"]["unit"] == "windows"
        n_test = clean.metrics["test"]["steps"]
        assert n_test == sum(int(e.samples.sum()) for e in parts["test"])
        assert 0.1 * dataset.steps < n_test < 0.3 * dataset.steps


def test_gbr_off_the_shelf_keeps_every_tree(follow_mcap: Path) -> None:
    """`early_stopping: false` keeps all n_estimators trees; the shipped GBR keeps the
    validation-best count, which is never worse on validation."""
    dataset = load_dataset([follow_mcap])
    settings = TrainConfig(seed=0)
    defaults = train_policy(
        "gbr",
        "follow",
        dataset,
        None,
        settings=settings,
        config={"n_estimators": 40, "early_stopping": False},
        log=lambda _l: None,
    )
    tuned = train_policy(
        "gbr",
        "follow",
        dataset,
        None,
        settings=settings,
        config={"n_estimators": 40},
        log=lambda _l: None,
    )
    outputs = defaults.manifest["training"]["outputs"]
    assert [outputs[o]["trees_kept"] for o in ("v", "omega")] == [40, 40]
    kept = [tuned.manifest["training"]["outputs"][o]["trees_kept"] for o in ("v", "omega")]
    assert all(1 <= k <= 40 for k in kept)
    assert tuned.metrics["val"]["mse"] <= defaults.metrics["val"]["mse"] + 1e-12
