"""Table I's factor tables: read from real artifacts and a real floor, nothing retrained."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from evaluation.error_floor import floor_over, measure
from evaluation.table1_diagnosis import diagnosis_main, read_runs, tabulate
from services.policy.train import train_policy
from services.policy.train_config import TrainConfig
from tests.helpers import collect_short_episodes


@pytest.fixture(scope="module")
def layout(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("diag")
    data = collect_short_episodes(root / "follow.mcap", "follow", 500, 8, 10.0)
    floors = root / "floors"
    floors.mkdir()
    (floors / "floor-follow.json").write_text(json.dumps(measure(data, progress=False)))
    for unit in ("episodes", "windows"):
        for seed in (0, 1):
            settings = TrainConfig(seed=seed, split=unit, epochs=1)
            for name, config in (("gbr", {"n_estimators": 5}), ("dbsoc", {"lstm": [8, 8]})):
                out = root / "artifacts" / unit / f"s{seed}" / f"{name}-follow"
                train_policy(
                    name,
                    "follow",
                    [data],
                    out,
                    settings=settings,
                    config=config,
                    log=lambda _l: None,
                )
    return root / "artifacts", floors, data


def test_each_setting_gets_its_spreads_ratios_and_floor(layout: tuple[Path, Path, Path]) -> None:
    artifacts, floors, _ = layout
    runs = read_runs(artifacts)
    assert set(runs) == {"episodes", "windows"}
    assert set(runs["episodes"]["follow"]["gbr"]) == {0, 1}
    floor = json.loads((floors / "floor-follow.json").read_text())
    tables = tabulate(runs, {"follow": floor})
    for unit in ("episodes", "windows"):
        cell = tables[unit]["follow"]
        gbr, dbsoc = (runs[unit]["follow"][p] for p in ("gbr", "dbsoc"))
        assert cell["ratio"]["seeds"] == {s: gbr[s]["test"] / dbsoc[s]["test"] for s in (0, 1)}
        assert cell["policies"]["gbr"]["test"]["n"] == 2
    # By episodes, the floor is over each seed's own test episodes; by windows, over all.
    test0 = runs["episodes"]["follow"]["gbr"][0]["split"]["test"]
    test1 = runs["episodes"]["follow"]["gbr"][1]["split"]["test"]
    expected = [floor_over(floor, list(t))["oracle"] for t in (test0, test1)]
    assert tables["episodes"]["follow"]["floor"]["oracle"]["mean"] == pytest.approx(
        sum(expected) / 2
    )
    assert tables["windows"]["follow"]["floor"]["oracle"]["mean"] == pytest.approx(
        floor_over(floor)["oracle"]
    )


def test_the_command_writes_json_and_markdown(
    layout: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    artifacts, floors, _ = layout
    out = tmp_path / "tables.json"
    heldout = collect_short_episodes(tmp_path / "heldout.mcap", "follow", 200, 99, 10.0)
    ns = argparse.Namespace(
        artifacts=artifacts,
        floors=floors,
        out=out,
        command_line="t",
        test_data=[f"follow={heldout}"],
    )
    assert diagnosis_main(ns) == 0
    report = json.loads(out.read_text())
    assert {"command", "revision", "date", "tables", "runs"} <= set(report)
    text = out.with_suffix(".md").read_text()
    assert "### episodes" in text and "### windows" in text and "| follow |" in text
    # Every artifact scored on the held-out seed, with its ratio per seed.
    cell = report["tables"]["windows"]["follow"]
    assert cell["policies"]["dbsoc"]["heldout"]["n"] == 2
    assert len(cell["heldout_ratio"]["seeds"]) == 2
    assert "| follow, held-out seed |" in text
    _, _, data = layout
    trained_on = argparse.Namespace(
        artifacts=artifacts, floors=floors, out=out, test_data=[f"follow={data}"]
    )
    assert diagnosis_main(trained_on) == 2
    assert "trained on the held-out data" in capsys.readouterr().err
    empty = argparse.Namespace(artifacts=tmp_path / "none", floors=floors, out=out, test_data=[])
    assert diagnosis_main(empty) == 2
    assert "no artifacts" in capsys.readouterr().err


def test_keep_carries_runs_that_have_no_artifact_now(
    layout: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    artifacts, floors, _ = layout
    first = tmp_path / "first.json"
    ns = argparse.Namespace(artifacts=artifacts, floors=floors, out=first, test_data=[])
    assert diagnosis_main(ns) == 0
    previous = json.loads(first.read_text())
    # An earlier study had a seed 7 that is not on this machine, and a seed 0 that is.
    old = previous["runs"]["episodes"]["follow"]["gbr"]
    old["7"] = {**old["0"], "test": 1.0}
    old["0"] = {**old["0"], "test": 99.0}
    first.write_text(json.dumps(previous))
    second = tmp_path / "second.json"
    keep = argparse.Namespace(
        artifacts=artifacts, floors=floors, out=second, test_data=[], keep=first
    )
    assert diagnosis_main(keep) == 0
    runs = json.loads(second.read_text())["runs"]["episodes"]["follow"]["gbr"]
    assert runs["7"]["carried"] is True and runs["7"]["test"] == 1.0
    assert "carried" not in runs["0"] and runs["0"]["test"] != 99.0  # the artifact wins
    broken = argparse.Namespace(
        artifacts=artifacts, floors=floors, out=second, test_data=[], keep=tmp_path / "x.json"
    )
    assert diagnosis_main(broken) == 2
