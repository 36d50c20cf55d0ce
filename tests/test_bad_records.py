"""A recording with garbage on several topics: every reader skips it, counts it, says so.

The recorder keeps what came off the wire, so a client that puts garbage on a
topic leaves undecodable records in the file. None of them may cost the
analysis of the file: `read_messages`, the dataset loader behind `train`,
`table1` and `plot-outputs`, `eval-tracking` and `render` all skip them,
count them per topic and print it; `--strict` makes each fail instead.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from schemas.errors import SchemaError
from schemas.mcap_io import McapReader, McapWriter, read_messages
from services.policy.dataset import load_dataset
from tests.helpers import collect_short_episodes

ROOT = Path(__file__).resolve().parents[1]
#: What a careless or hostile client might put on a topic, as the recorder keeps it.
GARBAGE = (
    b"not json at all",
    b'{"header": {"stamp": 1.0}, "v": "fast"}',
    b'{"header": {"stamp": NaN}}',
    b"\x00\xff\xfe",
)
POISONED = {
    "perception/tracks": "telesocial.Tracks",
    "pilot/cmd_vel": "telesocial.Twist",
    "sim/truth": "telesocial.SimTruth",
    "sensors/laser": "telesocial.Detections",
    "trial/event": "telesocial.TrialEvent",
}
EVERY = 97  # one garbage record after every this many good ones


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Counter[str]]:
    """(clean, poisoned, garbage records per topic): the same lockstep run, twice."""
    root = tmp_path_factory.mktemp("bad-records")
    clean = collect_short_episodes(root / "clean.mcap", "group", 400, 3, 8.0)
    poisoned = root / "poisoned.mcap"
    with McapReader(clean) as reader:
        metadata = next(
            m["data"] for m in reader.summary()["metadata"] if m["name"] == "telesocial"
        )
        records = list(reader.iter())
    injected: Counter[str] = Counter()
    names = list(POISONED)
    with McapWriter(poisoned, metadata=metadata) as writer:
        for i, recorded in enumerate(records):
            writer.write(recorded.topic, recorded.message, log_time=recorded.log_time)
            if i % EVERY == EVERY - 1:
                topic = names[sum(injected.values()) % len(names)]
                writer.write_raw(
                    topic,
                    POISONED[topic],
                    GARBAGE[sum(injected.values()) % len(GARBAGE)],
                    log_time_ns=round(recorded.log_time * 1e9),
                    publish_time_ns=0,
                    sequence=100_000 + i,
                )
                injected[topic] += 1
    assert set(injected) == set(POISONED)  # garbage on every one of those topics
    return clean, poisoned, injected


def telesocial(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "telesocial.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_read_messages_skips_and_counts_per_topic(files) -> None:
    clean, poisoned, injected = files
    stream = read_messages(poisoned)
    good = [(r.topic, r.log_time) for r in stream]
    assert good == [(r.topic, r.log_time) for r in read_messages(clean)]
    assert stream.rejected_by_topic == injected
    with pytest.raises(SchemaError, match="topic robot/"):
        list(read_messages(poisoned, errors="raise"))


def test_the_dataset_loader_of_train_table1_and_plot_outputs(files) -> None:
    clean, poisoned, injected = files
    ours, theirs = load_dataset([poisoned]), load_dataset([clean])
    assert ours.steps == theirs.steps and len(ours.episodes) == len(theirs.episodes)
    read = {"perception/tracks", "pilot/cmd_vel", "trial/event"}  # what a dataset reads
    assert ours.rejected == {k: n for k, n in injected.items() if k in read}
    assert ours.describe()["files"][0]["rejected"] == dict(sorted(ours.rejected.items()))
    with pytest.raises(SchemaError):
        load_dataset([poisoned], errors="raise")


def test_train_says_what_it_skipped_and_strict_fails(files, tmp_path: Path) -> None:
    _, poisoned, injected = files
    config = tmp_path / "gbr.json"
    config.write_text('{"n_estimators": 3}')
    common = ["train", "--policy", "gbr", "--task", "group", "--data", str(poisoned)]
    common += ["--config", str(config), "--quiet"]
    done = telesocial(*common, "--out", str(tmp_path / "gbr"))
    assert done.returncode == 0, done.stderr
    n = injected["perception/tracks"] + injected["pilot/cmd_vel"] + injected["trial/event"]
    assert f"skipped {n} undecodable messages" in done.stdout
    manifest = json.loads((tmp_path / "gbr" / "manifest.json").read_text())
    assert manifest["dataset"]["files"][0]["rejected"]["pilot/cmd_vel"] == injected["pilot/cmd_vel"]
    strict = telesocial(*common, "--out", str(tmp_path / "strict"), "--strict")
    assert strict.returncode == 2 and "robot/" in strict.stderr
    assert not (tmp_path / "strict").exists()


def test_table1_and_plot_outputs_skip_and_strict_fails(files, tmp_path: Path, capsys) -> None:
    from evaluation.plot_outputs import add_plot_outputs_args, plot_outputs_main
    from evaluation.table1 import add_table1_args, table1_main

    _, poisoned, _ = files
    parser = argparse.ArgumentParser()
    add_table1_args(parser)
    common = ["--group", str(poisoned), "--artifacts", str(tmp_path / "art"), "--policies", "gbr"]
    ns = parser.parse_args([*common, "--out", str(tmp_path / "t1"), "--epochs", "1"])
    assert table1_main(ns) == 0
    assert "table1 group: skipped" in capsys.readouterr().err
    strict = parser.parse_args([*common, "--out", str(tmp_path / "t2"), "--strict"])
    assert table1_main(strict) == 2
    assert "robot/" in capsys.readouterr().err

    parser = argparse.ArgumentParser()
    add_plot_outputs_args(parser)
    png = tmp_path / "fig5.png"
    args = ["--task", "group", "--data", str(poisoned), "--artifacts", str(tmp_path / "art")]
    args += ["--policies", "gbr", "--out", str(png)]
    assert plot_outputs_main(parser.parse_args(args)) == 0
    assert "undecodable" in capsys.readouterr().out
    assert json.loads(png.with_suffix(".json").read_text())["rejected"]
    assert plot_outputs_main(parser.parse_args([*args, "--strict"])) == 2


def test_eval_tracking_scores_the_poisoned_file_as_the_clean_one(files, tmp_path: Path) -> None:
    clean, poisoned, injected = files
    results = []
    for path in (clean, poisoned):
        out = tmp_path / f"{path.stem}.json"
        done = telesocial("eval-tracking", str(path), "--json", str(out))
        assert done.returncode == 0, done.stderr
        results.append(json.loads(out.read_text()))
    assert results[0]["scores"] == results[1]["scores"]
    scored = {"sim/truth", "sensors/laser", "perception/tracks"}  # what it reads of them
    assert results[1]["rejected"] == {k: n for k, n in sorted(injected.items()) if k in scored}
    assert results[0]["rejected"] == {}
    strict = telesocial("eval-tracking", str(poisoned), "--strict")
    assert strict.returncode == 2 and "undecodable" not in strict.stdout


def test_render_skips_counts_and_strict_fails(files, tmp_path: Path) -> None:
    from evaluation.render import RenderOptions, render

    clean, poisoned, injected = files
    summary = render(poisoned, tmp_path / "p.gif", RenderOptions(episode=0, size=96))
    reference = render(clean, tmp_path / "c.gif", RenderOptions(episode=0, size=96))
    assert summary.frames == reference.frames and summary.counts == reference.counts
    assert summary.rejected == dict(sorted(injected.items()))
    assert "undecodable" in summary.line()
    with pytest.raises(SchemaError):
        render(poisoned, tmp_path / "s.gif", RenderOptions(episode=0, size=96, strict=True))
