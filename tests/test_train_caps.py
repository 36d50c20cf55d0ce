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


def test_the_time_cap_stops_before_an_epoch_that_would_pass_it() -> None:
    """Each epoch takes 0.5 s (a sleep); the cap is 1.4 s. After epoch 2 (1.0 s) the next
    would end at 1.5 s, past the cap: it stops there, where a check after the epoch would
    have run a third and ended 0.1 s over the cap."""
    import numpy as np
    import torch

    from services.policy.training import _run_epochs

    torch.manual_seed(0)
    net = torch.nn.Linear(2, 2)
    x, y = torch.zeros(1, 2), torch.zeros(1, 2)

    def batches(_rng: np.random.Generator) -> list:
        time.sleep(0.5)
        return [(x, y, torch.ones(1, dtype=torch.bool))]

    settings = TrainConfig(epochs=10, patience=10, max_minutes=1.4 / 60)
    falling = iter(float(v) for v in range(10, 0, -1))
    fit = _run_epochs(net, batches, net, lambda: next(falling), settings, lambda _l: None, "t")
    assert fit["epochs"] == 2 and fit["stopped"].startswith("the time cap"), fit
