"""`train --max-minutes`: the cap holds (GBR included) and the screen says why training stopped."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from services.policy.train import train_policy
from services.policy.train_config import TrainConfig
from tests.helpers import LOADED, collect_short_episodes


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return collect_short_episodes(tmp_path_factory.mktemp("caps") / "d.mcap", "group", 600, 0, 10.0)


def test_gbr_stops_at_the_time_cap_and_says_so(demo: Path) -> None:
    lines: list[str] = []
    started = time.perf_counter()
    cap = 0.01  # minutes: 0.6 s, far less than 300 trees per output take
    result = train_policy(
        "gbr", "group", [demo], None, settings=TrainConfig(max_minutes=cap), log=lines.append
    )
    took = time.perf_counter() - started
    outputs = result.manifest["training"]["outputs"]
    assert all(o["time_capped"] for o in outputs.values())
    assert all(o["trees_fitted"] < 300 for o in outputs.values())
    assert any("time cap of 0.01 min" in line for line in lines), lines
    assert took < 30 * LOADED  # the fit itself stopped at the cap; loading and scoring remain


def test_a_recurrent_fit_says_why_it_stopped(demo: Path) -> None:
    lines: list[str] = []
    train_policy("lstm", "group", [demo], None, settings=TrainConfig(epochs=2), log=lines.append)
    assert any("stopped after epoch 2: the epoch cap of 2" in line for line in lines), lines
    lines.clear()
    train_policy(
        "lstm",
        "group",
        [demo],
        None,
        settings=TrainConfig(epochs=50, max_minutes=1e-4),
        log=lines.append,
    )
    assert any("stopped after epoch 1: the time cap" in line for line in lines), lines
