"""Config-only artifacts: the hard-coded controller with a chosen config, run from a spec
(`hardcoded@DIR`) wherever a learned policy's artifact runs, and refused when it is
tampered with or does not fit."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from evaluation.closed_loop import EpisodeKey, Job, run_jobs
from services.policy.artifact import MANIFEST, WEIGHTS, ArtifactError, content_hash
from services.policy.catalog import LoadError, catalog, identify, load_policy, parse_spec
from services.policy.config_artifact import write_config_artifact
from services.policy.hardcoded import HardcodedConfig
from services.policy.registry import create, load_artifact
from services.policy.switcher import PolicySwitcher
from tests.helpers import track_stream


def _tuned(out: Path, **config: float) -> str:
    return write_config_artifact(
        out, create("hardcoded", **config), task="follow", command="telesocial x", revision="r1"
    )


def _rewrite(path: Path, edit) -> None:
    """Edit the manifest and hash it again: consistent, but wrong inside."""
    manifest = json.loads((path / MANIFEST).read_text())
    edit(manifest)
    manifest["content_hash"] = content_hash(manifest, (path / WEIGHTS).read_bytes())
    (path / MANIFEST).write_text(json.dumps(manifest))


def test_a_tuned_config_loads_from_its_spec(tmp_path: Path) -> None:
    models = tmp_path / "models"
    digest = _tuned(models / "hardcoded-tuned-follow", distance=1.1, k_rho=2.5)
    manifest = json.loads((models / "hardcoded-tuned-follow" / MANIFEST).read_text())
    assert manifest["command"] == "telesocial x" and manifest["source_revision"] == "r1"
    assert manifest["weights"]["arrays"] == {}  # no weights, the file hashed all the same
    expected = HardcodedConfig(distance=1.1, k_rho=2.5)
    # By path, by name under the model directory, by content-hash prefix.
    for spec in (
        f"hardcoded@{models}/hardcoded-tuned-follow",
        "hardcoded@hardcoded-tuned-follow",
        f"hardcoded@{digest[:8]}",
    ):
        policy = load_policy(parse_spec(spec), models, "follow")
        assert policy.config == expected, spec
        assert policy.artifact == digest and policy.task == "follow"
    assert identify(parse_spec("hardcoded@hardcoded-tuned-follow"), models) == (
        f"hardcoded@{digest}"
    )
    # `policy list` shows it; a bare name is still the paper's controller, never the
    # newest tuned config beside it.
    listed = catalog(models)["artifacts"]
    assert [(a["artifact"], a["policy"]) for a in listed] == [
        ("hardcoded-tuned-follow", "hardcoded")
    ]
    bare = load_policy(parse_spec("hardcoded"), models, "follow")
    assert bare.config == HardcodedConfig() and bare.artifact == ""


def test_a_closed_loop_driver_runs_the_artifacts_config(tmp_path: Path) -> None:
    """The paper's defaults from an artifact drive exactly as the bare name does; other
    gains drive differently, and each result names the artifact that ran."""
    _tuned(tmp_path / "paper")
    _tuned(tmp_path / "brisk", k_rho=3.0, distance=1.0)
    keys = (EpisodeKey(100, 0),)
    drivers = ("hardcoded", f"hardcoded@{tmp_path}/paper", f"hardcoded@{tmp_path}/brisk")
    jobs = [Job("follow", d, keys, max_steps=40, name=f"d{i}") for i, d in enumerate(drivers)]
    bare, paper, brisk = (r.metrics for r in run_jobs(jobs))
    assert paper == bare
    assert brisk["pair_distance_m"] != bare["pair_distance_m"]


def test_the_policy_service_swaps_to_a_tuned_config(tmp_path: Path) -> None:
    """`policy use hardcoded@DIR`: the service's switcher, with the catalog's loader."""
    digest = _tuned(tmp_path / "tuned", k_rho=3.0, k_phi=2.5)
    sw = PolicySwitcher(
        create("hardcoded"),
        lambda spec: load_policy(spec, tmp_path),
        identify=lambda spec: identify(spec, tmp_path),
    )
    messages = track_stream(3100)  # a 10 ms tick for 30 s, and one past the deadline
    future = sw.use("hardcoded@tuned")
    i = 0
    # The candidate loads on a background thread: tick as the live loop does (10 ms
    # apart here) until it is in, bounded in time rather than in ticks, which a busy
    # machine would run through before the load ends.
    deadline = time.monotonic() + 30.0
    while not future.done():
        assert time.monotonic() < deadline, "the swap never completed"
        sw.tick(messages[i])
        i += 1
        time.sleep(0.01)
    assert future.result()["active"] == "hardcoded"
    status = sw.status_dict()
    assert status["active_artifact"] == digest and status["active_path"] == str(tmp_path / "tuned")
    tuned = create("hardcoded", k_rho=3.0, k_phi=2.5).act(messages[i])
    out = sw.tick(messages[i]).command
    assert (out.policy, out.v, out.omega) == ("hardcoded", *tuned)
    assert tuned != create("hardcoded").act(messages[i])  # the tuned gains, not the defaults


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda m: m["config"].update(k_rho=-1.0), "config does not fit hardcoded: k_rho"),
        (lambda m: m["config"].update(gain=2.0), "config does not fit hardcoded: gain: unknown"),
        (lambda m: m["config"].update(v_max=9.0), "config does not fit hardcoded: v_max"),
        (lambda m: m.update(policy="nosuch"), "not known"),
    ],
)
def test_a_config_that_does_not_fit_is_refused(tmp_path: Path, edit, match) -> None:
    path = tmp_path / "bad"
    _tuned(path)
    _rewrite(path, edit)
    with pytest.raises(ArtifactError, match=match):
        load_artifact(path)
    with pytest.raises(LoadError, match=match):  # what `trial` and `policy use` report
        load_policy(parse_spec(f"hardcoded@{path}"), tmp_path)


def test_an_edited_config_no_longer_matches_its_hash(tmp_path: Path) -> None:
    path = tmp_path / "edited"
    _tuned(path, k_rho=2.0)
    manifest = json.loads((path / MANIFEST).read_text())
    manifest["config"]["k_rho"] = 3.0  # edited by hand, hash left as it was
    (path / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ArtifactError, match="content hash mismatch"):
        load_artifact(path)
    (path / WEIGHTS).unlink()
    with pytest.raises(ArtifactError, match=r"no weights\.npz"):
        load_artifact(path)


def test_weights_for_a_policy_without_weights_are_refused(tmp_path: Path) -> None:
    from services.policy.artifact import write_artifact

    path = tmp_path / "weighted"
    manifest = {"policy": "hardcoded", "task": "follow", "config": {}}
    write_artifact(path, manifest, {"w": np.zeros(3)})
    with pytest.raises(ArtifactError, match="takes no weights"):
        load_artifact(path)


def test_the_writer_refuses_what_it_cannot_write(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="has weights"):
        write_config_artifact(
            tmp_path / "g", create("gbr"), task="group", command="c", revision="r"
        )
    with pytest.raises(ValueError, match="config"):
        write_config_artifact(
            tmp_path / "h",
            create("hardcoded"),
            task="group",
            command="c",
            revision="r",
            extra={"config": {}},
        )
    assert not (tmp_path / "g").exists() and not (tmp_path / "h").exists()
