"""`evaluation.rescore`: old trial rows re-scored with the current formula."""

from __future__ import annotations

import json
from pathlib import Path

from evaluation.rescore import main, read_rows
from evaluation.social_metrics import social_score


def _row(driver: str, lost: float) -> dict:
    return {
        "task": "follow",
        "driver": driver,
        "seconds": 60.0,
        "lost": lost,
        "in_band": 1.0 - lost,
        "target_in_camera": 1.0,
        "alpha_mean": 0.5,
        "social_score": 0.0,  # what an older formula gave: carried, not recomputed
    }


def test_rows_are_rescored_with_the_current_formula(tmp_path: Path, capsys) -> None:
    path = tmp_path / "episodes.jsonl"
    rows = [_row("good", 0.0), _row("good", 0.1), _row("bad", 0.8)]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert set(read_rows([path])["follow"]) == {"good", "bad"}
    assert main([str(path)]) == 0
    out = capsys.readouterr().out
    good = (social_score("follow", rows[0]) + social_score("follow", rows[1])) / 2
    assert f"| good | 0.00 | {good:.2f}" in out
    assert out.index("| good |") < out.index("| bad |")  # best first


def test_a_line_that_is_not_a_row_is_named(tmp_path: Path, capsys) -> None:
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps(_row("a", 0.0)) + "\n{broken\n")
    assert main([str(path)]) == 2
    assert f"{path}:2" in capsys.readouterr().err
