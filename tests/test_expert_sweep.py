"""The many-seed expert evaluation: seed ranges, pooling real per-seed reports, the CLI."""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path

import pytest

from evaluation.expert_quality import evaluate
from evaluation.expert_sweep import main, parse_seeds, pool
from services.sim.expert import PilotConfig


def test_seed_ranges_and_lists() -> None:
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("7") == [7]
    assert parse_seeds("4-5, 1,9-9") == [4, 5, 1, 9]
    for bad in ("5-2", "x", "", "1-", "1,,2"):
        with pytest.raises(ValueError, match="seed"):
            parse_seeds(bad)


@pytest.fixture(scope="module")
def follow_reports() -> list[dict]:
    """Two seeds' real follow reports, two episodes each."""
    return [evaluate(["follow"], 2, seed, PilotConfig(), progress=False) for seed in (0, 1)]


def test_pooling_sums_counts_and_spans_figures(follow_reports: list[dict]) -> None:
    pooled = pool(["follow"], follow_reports)["follow"]
    summaries = [r["follow"]["summary"] for r in follow_reports]
    figures = pooled["figures"]
    assert figures["episodes"] == 4
    assert figures["steps"] == sum(s["steps"] for s in summaries)
    assert figures["collisions"] == sum(s["collisions"] for s in summaries)
    means = [s["mean_distance"] for s in summaries]
    assert figures["mean_distance"] == [min(means), max(means)]
    assert pooled["seeds_passing"] == sum(s["pass"] for s in summaries)
    assert set(pooled["checks_passing"]) == set(summaries[0]["checks"])


def test_pooling_lists_each_episode_out_of_range_too_long(follow_reports: list[dict]) -> None:
    reports = copy.deepcopy(follow_reports)
    # Mark one real episode as lost for 2.5 s, as the evaluator would have reported it.
    reports[1]["follow"]["episodes"][1]["longest_out_of_range_s"] = 2.5
    pooled = pool(["follow"], reports)["follow"]["episodes_out_over_2s"]
    marked = {"seed": 1, "episode": 1, "s": 2.5}
    assert marked in pooled
    # Every other episode is listed as it was: the marked one is the only difference.
    untouched = pool(["follow"], follow_reports)["follow"]["episodes_out_over_2s"]
    assert [e for e in pooled if e != marked] == untouched


def test_cli_runs_seeds_in_parallel_and_writes_every_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sweep.json"
    code = main(
        ["--task", "follow", "--seeds", "2,0", "--episodes", "2", "--jobs", "2"]
        + ["--json", str(out)]
    )
    body = json.loads(out.read_text())
    assert [r["seed"] for r in body["reports"]] == [2, 0]  # in the order given
    # Two worker processes, neither of them this one: the seeds ran side by side
    # (each takes about a second; a worker starts in milliseconds).
    pids = {r["worker_pid"] for r in body["reports"]}
    assert len(pids) == 2 and os.getpid() not in pids
    passing = body["pooled"]["follow"]["seeds_passing"]
    assert code == (0 if passing == 2 else 1)
    printed = capsys.readouterr()
    assert "follow:" in printed.out and ("PASS" in printed.out or "FAIL" in printed.out)
    assert printed.err.count("[seed ") == 2


def test_cli_rejects_a_bad_seed_range(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--seeds", "9-3"])
    assert exit_info.value.code == 2
    assert "bad seed range" in capsys.readouterr().err
