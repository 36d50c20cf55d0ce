"""Every registered policy trains briefly on a real collected MCAP, saves, loads from its
artifact alone, acts, and acts step by step exactly as it is evaluated offline."""

from __future__ import annotations

import argparse
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from schemas.mcap_io import McapWriter, read_by_topic
from schemas.messages import Header, Track, Tracks
from services.policy.artifact import (
    MANIFEST,
    WEIGHTS,
    ArtifactError,
    content_hash,
    read_artifact,
    write_artifact,
)
from services.policy.base import LIMITS, LearnedPolicy
from services.policy.dataset import Dataset, load_dataset
from services.policy.registry import (
    UnknownPolicyError,
    create,
    known_policies,
    load_artifact,
    policy_class,
)
from services.policy.train import train_policy
from services.policy.train_config import TrainConfig
from tests.helpers import collect_short_episodes

LEARNED = ["conv", "dbsoc", "gbr", "lstm"]
#: Brief training: enough to move the weights, small enough for the suite's budget.
BRIEF = TrainConfig(epochs=2, batch_size=4, seq_len=20, frame_batch=64)
SMALL = {"gbr": {"n_estimators": 15}}


@pytest.fixture(scope="session")
def group_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """600 real lockstep steps of the group task in 12 s episodes (5 episodes)."""
    path = tmp_path_factory.mktemp("policy-data") / "group.mcap"
    return collect_short_episodes(path, "group", 600, 7, 12.0)


@pytest.fixture(scope="session")
def dataset(group_mcap: Path) -> Dataset:
    return load_dataset([group_mcap])


@pytest.fixture(scope="session")
def artifacts(tmp_path_factory: pytest.TempPathFactory, dataset: Dataset) -> Path:
    """Every learned policy trained briefly; <root>/<policy>-group/ as table1 names them."""
    root = tmp_path_factory.mktemp("policy-artifacts")
    for name in LEARNED:
        train_policy(
            name,
            "group",
            dataset,
            root / f"{name}-group",
            settings=BRIEF,
            config=SMALL.get(name, {}),
            log=lambda _line: None,
        )
    return root


def test_the_registry_knows_the_five_policies() -> None:
    assert known_policies() == ["conv", "dbsoc", "gbr", "hardcoded", "lstm"]
    for name in known_policies():
        assert policy_class(name).name == name


def test_an_unknown_name_fails_listing_the_known_ones() -> None:
    with pytest.raises(UnknownPolicyError) as info:
        create("dbsocc")
    assert isinstance(info.value, ValueError)
    for name in known_policies():
        assert name in str(info.value)


def test_a_bad_config_key_is_named() -> None:
    with pytest.raises(ValueError, match="imgae"):
        create("dbsoc", imgae={"size": 32})
    with pytest.raises(ValueError, match="size"):
        create("dbsoc", image={"size": 4})


@pytest.mark.parametrize("name", known_policies())
def test_create_gives_a_policy_that_acts(name: str, dataset: Dataset) -> None:
    policy = create(name)
    assert policy.name == name and policy.artifact == "" and policy.task == ""
    policy.reset()
    for message in dataset.episodes[0].tracks[:30]:
        v, omega = policy.act(message)
        assert isinstance(v, float) and isinstance(omega, float)
        assert LIMITS.v_min <= v <= LIMITS.v_max and abs(omega) <= LIMITS.omega_max
    # Nobody in view: still a pair of finite floats inside the envelope.
    v, omega = policy.act(Tracks(header=Header(stamp=1.0)))
    assert isinstance(v, float) and isinstance(omega, float)
    assert math.isfinite(v) and math.isfinite(omega)
    assert LIMITS.v_min <= v <= LIMITS.v_max and abs(omega) <= LIMITS.omega_max
    if name == "hardcoded":
        assert (v, omega) == (0.0, 0.0)  # no one to approach: it stands still


@pytest.mark.parametrize("name", LEARNED)
def test_trains_saves_and_loads_from_the_artifact_alone(
    name: str, artifacts: Path, dataset: Dataset, tmp_path: Path
) -> None:
    # Moved elsewhere: loading needs nothing but the directory's own files.
    moved = tmp_path / "moved"
    shutil.copytree(artifacts / f"{name}-group", moved)
    manifest, _ = read_artifact(moved)
    policy = load_artifact(moved)
    assert policy.name == name
    assert policy.artifact == manifest["content_hash"] and len(policy.artifact) == 64
    assert policy.task == "group"
    assert manifest["policy"] == name and manifest["task"] == "group"
    assert manifest["dataset"]["hash"] == dataset.hash
    assert set(manifest["split"]) >= {"seed", "train", "val", "test"}
    for part in ("train", "val", "test"):
        assert math.isfinite(manifest["metrics"][part]["mse"])
    # The loaded policy is the trained one: its test MSE is the manifest's, to rounding.
    test = dataset.select(manifest["split"]["test"])
    pred = np.concatenate([policy.predict(e.tracks) for e in test])
    true = np.concatenate([e.actions for e in test])
    assert np.mean((pred - true) ** 2) == pytest.approx(manifest["metrics"]["test"]["mse"], 1e-9)
    # ...and training moved it off the untrained policy.
    untrained = create(name).predict(test[0].tracks)
    assert not np.allclose(untrained, policy.predict(test[0].tracks))


@pytest.mark.parametrize("name", known_policies())
def test_serving_equals_offline_evaluation(name: str, artifacts: Path, dataset: Dataset) -> None:
    """act() message by message from reset() == predict() on the whole sequence, to 1e-5."""
    policy = create(name) if name == "hardcoded" else load_artifact(artifacts / f"{name}-group")
    for episode in dataset.episodes[:2]:
        offline = policy.predict(episode.tracks)
        policy.reset()
        online = np.array([policy.act(m) for m in episode.tracks])
        assert offline.shape == online.shape == (len(episode), 2)
        np.testing.assert_allclose(online, offline, rtol=0, atol=1e-5)
    # reset() really forgets: the same episode again gives the same outputs.
    policy.reset()
    again = np.array([policy.act(m) for m in dataset.episodes[1].tracks])
    np.testing.assert_allclose(again, online, rtol=0, atol=1e-7)


@pytest.mark.parametrize("name", ["dbsoc", "lstm"])
def test_the_policies_with_history_use_it(name: str, artifacts: Path, dataset: Dataset) -> None:
    """The same message after different pasts gives a different command (state inside)."""
    policy = load_artifact(artifacts / f"{name}-group")
    first, other = dataset.episodes[0].tracks, dataset.episodes[3].tracks
    policy.reset()
    fresh = policy.act(first[50])
    policy.reset()
    for m in other[:50]:
        policy.act(m)
    assert policy.act(first[50]) != fresh


def test_closed_loop_in_the_lockstep_runner(artifacts: Path, tmp_path: Path) -> None:
    from evaluation.lockstep import LockstepRunner

    policy = load_artifact(artifacts / "dbsoc-group")
    out = tmp_path / "closed.mcap"
    with McapWriter(out) as writer:
        LockstepRunner("group", seed=3, policy=policy, writer=writer).run(40)
    commands = read_by_topic(out, ["policy/cmd_vel"])["policy/cmd_vel"]
    assert len(commands) == 40
    assert {c.message.policy for c in commands} == {"dbsoc"}
    assert {c.message.artifact for c in commands} == {policy.artifact}


# --- artifacts that must not load


def _rewrite(path: Path, edit) -> None:
    """Edit the manifest and recompute its hash: consistent, but wrong inside."""
    manifest = json.loads((path / MANIFEST).read_text())
    edit(manifest)
    manifest["content_hash"] = content_hash(manifest, (path / WEIGHTS).read_bytes())
    (path / MANIFEST).write_text(json.dumps(manifest))


@pytest.fixture
def copy_of(artifacts: Path, tmp_path: Path):
    def make(name: str) -> Path:
        dest = tmp_path / name
        shutil.copytree(artifacts / f"{name}-group", dest)
        return dest

    return make


def test_a_missing_artifact(tmp_path: Path, copy_of) -> None:
    with pytest.raises(ArtifactError, match="not an artifact directory"):
        load_artifact(tmp_path / "nowhere")
    path = copy_of("lstm")
    (path / WEIGHTS).unlink()
    with pytest.raises(ArtifactError, match=WEIGHTS):
        load_artifact(path)
    path = copy_of("gbr")
    (path / MANIFEST).unlink()
    with pytest.raises(ArtifactError, match=MANIFEST):
        load_artifact(path)


def test_truncated_weights_fail_the_content_hash(copy_of) -> None:
    path = copy_of("dbsoc")
    data = (path / WEIGHTS).read_bytes()
    (path / WEIGHTS).write_bytes(data[: len(data) // 2])
    with pytest.raises(ArtifactError, match="content hash mismatch"):
        load_artifact(path)


def test_an_edited_manifest_fails_the_content_hash(copy_of) -> None:
    path = copy_of("conv")
    manifest = json.loads((path / MANIFEST).read_text())
    manifest["metrics"]["test"]["mse"] = 0.0
    (path / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ArtifactError, match="content hash mismatch"):
        load_artifact(path)


def test_a_manifest_that_is_not_json(copy_of) -> None:
    path = copy_of("lstm")
    (path / MANIFEST).write_text('{"policy": "lstm", ')
    with pytest.raises(ArtifactError, match="not valid JSON"):
        load_artifact(path)


@pytest.mark.parametrize(
    ("name", "edit", "match"),
    [
        ("dbsoc", lambda m: m["config"]["image"].update(size=32), "weights do not match"),
        ("lstm", lambda m: m["config"].update(lstm=[64, 32]), "weights do not match"),
        ("lstm", lambda m: m["config"].update(k=3), "normalisation"),
        ("conv", lambda m: m["config"].update(dense=[50]), "weights do not match"),
        ("gbr", lambda m: m["config"].update(k=1, steps=1), "gbr trees test input"),
        ("dbsoc", lambda m: m.update(policy="dbsoc2"), "not known"),
        ("dbsoc", lambda m: m.update(policy="hardcoded"), "takes no weights"),
        ("lstm", lambda m: m["config"].update(history=-1), "history"),
        ("gbr", lambda m: m.update(format="something/2"), "format"),
    ],
)
def test_a_manifest_that_does_not_fit_its_weights(copy_of, name, edit, match) -> None:
    path = copy_of(name)
    _rewrite(path, edit)
    with pytest.raises(ArtifactError, match=match):
        load_artifact(path)


def test_weights_swapped_between_artifacts(copy_of) -> None:
    """Another policy's weights with a manifest re-hashed over them: a shape mismatch."""
    lstm, dbsoc = copy_of("lstm"), copy_of("dbsoc")
    shutil.copy(dbsoc / WEIGHTS, lstm / WEIGHTS)
    manifest, arrays = read_artifact(dbsoc)
    _rewrite(lstm, lambda m: m.update(weights=manifest["weights"]))
    with pytest.raises(ArtifactError, match="weights do not match"):
        load_artifact(lstm)
    assert arrays  # the dbsoc artifact itself is intact


def test_write_artifact_refuses_object_arrays(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="numeric"):
        write_artifact(tmp_path / "a", {"policy": "x"}, {"w": np.array([object()])})


# --- CLI functions


def _train_ns(**kw) -> argparse.Namespace:
    from services.policy.train import add_train_args

    parser = argparse.ArgumentParser()
    add_train_args(parser)
    args = []
    for key, value in kw.items():
        args += [f"--{key.replace('_', '-')}", *([str(value)] if value is not True else [])]
    return parser.parse_args(args)


def test_train_main_writes_an_artifact(group_mcap: Path, tmp_path: Path, capsys) -> None:
    from services.policy.train import train_main

    config = tmp_path / "gbr.json"
    config.write_text(json.dumps({"n_estimators": 5}))
    out = tmp_path / "gbr"
    ns = _train_ns(policy="gbr", task="group", data=group_mcap, out=out, config=config, quiet=True)
    assert train_main(ns) == 0
    assert "test MSE" in capsys.readouterr().out
    policy = load_artifact(out)
    assert isinstance(policy, LearnedPolicy) and policy.config.n_estimators == 5


def test_train_main_refuses_bad_input(group_mcap: Path, tmp_path: Path, capsys) -> None:
    from services.policy.train import train_main

    common = {"data": group_mcap, "out": tmp_path / "x", "quiet": True}
    assert train_main(_train_ns(policy="nope", task="group", **common)) == 2
    assert "known" in capsys.readouterr().err
    assert train_main(_train_ns(policy="hardcoded", task="group", **common)) == 2
    assert train_main(_train_ns(policy="lstm", task="follow", **common)) == 2
    assert "another task" in capsys.readouterr().err
    assert train_main(_train_ns(policy="lstm", task="group", epochs=0, **common)) == 2
    assert not (tmp_path / "x").exists()


def test_table1_and_plot_outputs_from_trained_artifacts(
    group_mcap: Path, artifacts: Path, tmp_path: Path
) -> None:
    from evaluation.plot_outputs import add_plot_outputs_args, plot_outputs_main
    from evaluation.table1 import add_table1_args, table1_main

    parser = argparse.ArgumentParser()
    add_table1_args(parser)
    out = tmp_path / "table1"
    ns = parser.parse_args(
        ["--group", str(group_mcap), "--artifacts", str(artifacts), "--out", str(out), "--reuse"]
    )
    assert table1_main(ns) == 0
    report = json.loads((out / "table1.json").read_text())
    assert report["command"].startswith("telesocial table1") and report["revision"]
    group = report["results"]["group"]["seeds"]["0"]["policies"]
    assert set(group) == {*LEARNED, "hardcoded"}
    for name in LEARNED:  # reused, not retrained
        assert (
            group[name]["content_hash"]
            == read_artifact(artifacts / f"{name}-group")[0]["content_hash"]
        )
    assert report["claims"]["group"]["mean_test_ranking"][0] in LEARNED
    shares = report["results"]["group"]["seeds"]["0"]["large_omega_share"]
    assert set(shares) == {"demonstrated", *LEARNED} and all(0 <= x <= 1 for x in shares.values())
    text = (out / "table1.md").read_text()
    assert "DBSoC" in text and "0.0031" in text  # ours next to the paper's
    assert "> command: `telesocial table1" in text and "> revision: " in text

    parser = argparse.ArgumentParser()
    add_plot_outputs_args(parser)
    png = tmp_path / "fig5" / "group.png"
    ns = parser.parse_args(
        ["--task", "group", "--data", str(group_mcap), "--artifacts", str(artifacts)]
        + ["--out", str(png), "--max-points", "300"]
    )
    assert plot_outputs_main(ns) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stats = json.loads(png.with_suffix(".json").read_text())
    assert set(stats["predicted"]) == set(LEARNED)
    assert stats["test_steps"] == report["results"]["group"]["seeds"]["0"]["split"]["steps"]["test"]
    # Fig. 5's number and Table I's are the same figure, computed twice.
    assert stats["predicted"]["dbsoc"]["large_omega_fraction"] == pytest.approx(shares["dbsoc"])


def test_table1_over_seeds_reports_the_spread_and_every_seed(
    group_mcap: Path, tmp_path: Path
) -> None:
    from evaluation.table1 import add_table1_args, table1_main

    parser = argparse.ArgumentParser()
    add_table1_args(parser)
    out, art = tmp_path / "t1", tmp_path / "art"
    args = ["--group", str(group_mcap), "--artifacts", str(art), "--out", str(out)]
    args += ["--seeds", "0-1", "--policies", "gbr,lstm", "--epochs", "1", "--quiet"]
    assert table1_main(parser.parse_args(args)) == 0
    assert (art / "s0" / "gbr-group" / "manifest.json").is_file()
    assert (art / "s1" / "lstm-group" / "manifest.json").is_file()
    report = json.loads((out / "table1.json").read_text())
    runs = report["results"]["group"]["seeds"]
    assert set(runs) == {"0", "1"}
    assert runs["0"]["split"]["seed"] == 0 and runs["1"]["split"]["seed"] == 1
    tests = [runs[s]["policies"]["lstm"]["metrics"]["test"]["mse"] for s in ("0", "1")]
    stats = report["results"]["group"]["summary"]["mse"]["lstm"]["test"]
    assert stats["n"] == 2 and stats["min"] == min(tests) and stats["max"] == max(tests)
    assert stats["mean"] == pytest.approx(sum(tests) / 2)
    claims = report["claims"]["group"]
    assert claims["n_seeds"] == 2 and set(claims["seeds"]) == {"0", "1"}
    text = (out / "table1.md").read_text()
    assert "Seeds 0, 1." in text and " ± " in text and "| group | 1 |" in text
    # A second run reuses nothing without --reuse, but with it reads both seeds back.
    again = parser.parse_args([*args[:-1], "--reuse", "--quiet"])
    assert table1_main(again) == 0
    rerun = json.loads((out / "table1.json").read_text())["results"]["group"]["seeds"]
    assert (
        rerun["1"]["policies"]["lstm"]["content_hash"]
        == runs["1"]["policies"]["lstm"]["content_hash"]
    )


def test_hardcoded_keeps_the_closest_person_at_social_distance() -> None:
    policy = create("hardcoded")

    def one(x: float, y: float, *others: tuple[float, float]) -> tuple[float, float]:
        people = [(x, y), *others]
        tracks = [
            Track(
                id=i,
                rho=math.hypot(px, py),
                phi=math.atan2(py, px),
                rho_dot=0.0,
                phi_dot=0.0,
                x=px,
                y=py,
                vx=0.0,
                vy=0.0,
                confidence=1.0,
                age=1.0,
                is_target=i == 1,  # the target is ignored: the closest person counts
            )
            for i, (px, py) in enumerate(people)
        ]
        return policy.act(Tracks(header=Header(stamp=0.0), tracks=tracks))

    assert one(1.3, 0.0) == (0.0, 0.0)
    v, omega = one(2.3, 0.0, (4.0, 1.0))
    assert v > 0 and omega == 0.0
    v, omega = one(0.8, 0.0)
    assert v < 0 and omega == 0.0
    v, omega = one(1.3, 0.5, (3.0, -2.0))  # to the left: turn left
    assert omega > 0
    v, omega = one(-1.0, -0.1)  # behind, slightly right: turn right, do not drive
    assert omega == -LIMITS.omega_max and v == 0.0
    v, omega = one(20.0, 0.0)
    assert v == LIMITS.v_max


def test_a_directory_given_as_a_policy_name_gets_the_name_at_dir_hint() -> None:
    from services.policy.catalog import LoadError, load_policy, parse_spec

    models = Path(__file__).resolve().parents[1] / "models"
    with pytest.raises(LoadError, match=r"give NAME@DIR, e\.g\. lstm@lstm-group"):
        load_policy(parse_spec("lstm-group"), models)
    with pytest.raises(LoadError) as plain:
        load_policy(parse_spec("nosuch"), models)
    assert "NAME@DIR" not in str(plain.value)
