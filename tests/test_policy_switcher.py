"""The swap state machine without Zenoh: exact warm-up, failures that change nothing,
fallback within the tick, shadow and promote."""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import torch

from schemas.messages import Tracks
from services.policy.base import Policy
from services.policy.catalog import LoadError, Spec
from services.policy.registry import create
from services.policy.switcher import (
    BusyError,
    PolicySwitcher,
    SwitcherConfig,
    TickResult,
    ValidationError,
)
from telesocial.config import ConfigError
from tests.helpers import track_stream as stream

torch.set_num_threads(1)


@dataclass(frozen=True)
class NoConfig:
    pass


class Scripted(Policy):
    """Returns (0.1, 0) until step `fail_at`, then raises or returns NaN."""

    name = "scripted"  # type: ignore[misc]
    Config = NoConfig

    def __init__(self, fail_at: int = 10**9, how: str = "raise") -> None:
        super().__init__()
        self.fail_at, self.how, self.steps = fail_at, how, 0

    def reset(self) -> None:
        self.steps = 0

    def act(self, tracks: Tracks) -> tuple[float, float]:
        self.steps += 1
        if self.steps > self.fail_at:
            if self.how == "raise":
                raise RuntimeError("scripted failure")
            return float("nan"), 0.0
        return 0.1, 0.0


def loader(**extra: Callable[[], Policy]) -> Callable[[Spec], Policy]:
    def load(spec: Spec) -> Policy:
        if spec.name in extra:
            return extra[spec.name]()
        return create(spec.name)  # untrained learned policies: seeded, identical weights

    return load


def tick_until(
    sw: PolicySwitcher, messages: list[Tracks], start: int, future: Future[Any]
) -> tuple[int, list[TickResult]]:
    """Tick `messages[start:]` (pausing so the warm-up thread runs) until `future` is done."""
    results = []
    i = start
    deadline = time.monotonic() + 20
    while not future.done():
        assert time.monotonic() < deadline, "the swap never completed"
        results.append(sw.tick(messages[i]))
        i += 1
        time.sleep(0.01)
    return i, results


def reference(name: str, messages: list[Tracks]) -> np.ndarray:
    policy = create(name)
    policy.reset()
    return np.array([policy.act(m) for m in messages])


@pytest.mark.parametrize("name", ["dbsoc", "lstm"])
def test_first_command_after_swap_equals_a_policy_that_ran_all_along(name: str) -> None:
    messages = stream(400)
    expected = reference(name, messages)
    sw = PolicySwitcher(create("hardcoded"), loader())
    for m in messages[:40]:
        sw.tick(m)
    future = sw.use(name)
    i, results = tick_until(sw, messages, 40, future)
    reply = future.result()
    first = results[-1].command
    assert first.policy == name and results[-2].command.policy == "hardcoded"
    assert reply["exact"] and reply["warmup_steps"] >= 40
    assert np.allclose([first.v, first.omega], expected[i - 1], atol=1e-5), (first, expected[i - 1])
    # ...and it stays on the reference afterwards.
    for j in range(i, i + 5):
        out = sw.tick(messages[j]).command
        assert np.allclose([out.v, out.omega], expected[j], atol=1e-5)
    swap = [e for r in results for e in r.events if e.kind == "swap"]
    assert len(swap) == 1
    assert swap[0].data["from_policy"] == "hardcoded" and swap[0].data["to_policy"] == name


def test_swapping_back_to_a_kept_policy_catches_up_exactly() -> None:
    messages = stream(600)
    expected = reference("dbsoc", messages)
    sw = PolicySwitcher(create("hardcoded"), loader())
    i = 0
    for _ in range(3):  # dbsoc, hardcoded, dbsoc, ...
        for name in ("dbsoc", "hardcoded"):
            future = sw.use(name)
            i, results = tick_until(sw, messages, i, future)
            out = results[-1].command
            assert out.policy == name
            if name == "dbsoc":
                assert np.allclose([out.v, out.omega], expected[i - 1], atol=1e-5)
                assert future.result()["exact"]
            i += 3
            for j in range(i - 3, i):
                sw.tick(messages[j])
    assert sw.swaps == 6 and sw.failed_swaps == 0


def test_warm_up_beyond_the_history_cap_is_flagged_inexact() -> None:
    messages = stream(400)
    sw = PolicySwitcher(create("hardcoded"), loader(), SwitcherConfig(warmup_max=20))
    for m in messages[:40]:
        sw.tick(m)
    future = sw.use("lstm")
    tick_until(sw, messages, 40, future)
    assert future.result()["exact"] is False
    assert future.result()["warmup_steps"] >= 20


def test_a_failed_load_keeps_the_active_policy_and_says_why() -> None:
    def broken() -> Policy:
        raise LoadError("artifact models/x: content hash mismatch")

    messages = stream(30)
    sw = PolicySwitcher(create("hardcoded"), loader(broken=broken))
    sw.tick(messages[0])
    future = sw.use("broken")
    with pytest.raises(LoadError, match="content hash mismatch"):
        future.result(timeout=5)
    out = sw.tick(messages[1])
    assert out.command.policy == "hardcoded" and sw.active.name == "hardcoded"
    assert [e.kind for e in out.events] == ["use_failed"]
    assert "content hash mismatch" in sw.status_dict()["last_error"]
    assert sw.status_dict()["preparing"] is None  # a new request is accepted again
    sw.use("hardcoded")


def test_a_candidate_with_non_finite_warm_up_output_is_rejected() -> None:
    messages = stream(30)
    sw = PolicySwitcher(create("hardcoded"), loader(nan=lambda: Scripted(5, "nan")))
    for m in messages[:20]:
        sw.tick(m)
    future = sw.use("nan")
    with pytest.raises(ValidationError, match="non-finite"):
        future.result(timeout=5)
    assert sw.tick(messages[20]).command.policy == "hardcoded"


def test_a_second_request_while_one_is_prepared_is_refused() -> None:
    sw = PolicySwitcher(create("hardcoded"), loader())
    for m in stream(50):
        sw.tick(m)
    messages = stream(400)
    future = sw.use("dbsoc")
    with pytest.raises(BusyError, match="busy"):
        sw.use("lstm")
    # Let it finish: torch's seeded construction (global RNG) must not overlap another test's.
    tick_until(sw, messages, 0, future)


@pytest.mark.parametrize("how", ["raise", "nan"])
def test_a_policy_failing_at_run_time_falls_back_within_the_tick(how: str) -> None:
    messages = stream(30)
    sw = PolicySwitcher(Scripted(fail_at=10, how=how), loader())
    hardcoded = create("hardcoded")
    for i, m in enumerate(messages):
        out = sw.tick(m)
        if i < 10:
            assert out.command.policy == "scripted"
        else:
            # The failing tick itself is answered by hardcoded.
            assert out.command.policy == "hardcoded"
            assert (out.command.v, out.command.omega) == hardcoded.act(m)
        if i == 10:
            assert [e.kind for e in out.events] == ["fallback"] and out.status_changed
    status = sw.status_dict()
    assert status["active"] == "hardcoded" and status["errors"] == 1 and status["fallbacks"] == 1
    assert "scripted" in status["last_error"]


def test_shadow_runs_without_control_reports_divergence_and_promotes_warm() -> None:
    messages = stream(400)
    expected = reference("dbsoc", messages)
    sw = PolicySwitcher(create("hardcoded"), loader())
    for m in messages[:30]:
        sw.tick(m)
    future = sw.shadow("dbsoc")
    i, results = tick_until(sw, messages, 30, future)
    assert results[-1].command.policy == "hardcoded"  # control stays with the active one
    shadow = results[-1].shadow
    assert shadow is not None and shadow.policy == "dbsoc" and shadow.source == "shadow"
    assert np.allclose([shadow.v, shadow.omega], expected[i - 1], atol=1e-5)
    for m in messages[i : i + 10]:
        sw.tick(m)
    i += 10
    divergence = sw.status_dict()["shadow_divergence"]
    assert divergence is not None and divergence > 0
    assert sw.status_message().shadow == "dbsoc"
    promoted = sw.promote()
    out = sw.tick(messages[i])
    assert promoted.done() and promoted.result()["op"] == "promote"
    assert out.command.policy == "dbsoc" and out.shadow is None
    assert np.allclose([out.command.v, out.command.omega], expected[i], atol=1e-5)
    assert [e.kind for e in out.events] == ["swap"] and out.events[0].data["reason"] == "promote"


def test_shadow_that_fails_is_dropped_and_control_is_untouched() -> None:
    messages = stream(300)
    sw = PolicySwitcher(create("hardcoded"), loader(flaky=lambda: Scripted(fail_at=12)))
    for m in messages[:5]:
        sw.tick(m)
    future = sw.shadow("flaky")
    i, _ = tick_until(sw, messages, 5, future)
    kinds = []
    for m in messages[i:]:
        out = sw.tick(m)
        kinds += [e.kind for e in out.events]
        assert out.command.policy == "hardcoded"
    assert kinds == ["shadow_failed"] and sw.shadow_policy is None


def test_promote_without_shadow_and_bad_config_are_clear_errors() -> None:
    sw = PolicySwitcher(create("hardcoded"), loader())
    with pytest.raises(LoadError, match="no shadow"):
        sw.promote()
    with pytest.raises(ConfigError, match="warmup_max"):
        SwitcherConfig(warmup_max=5)


def test_status_has_latency_percentiles_and_tick_counts() -> None:
    sw = PolicySwitcher(create("dbsoc"), loader())
    for m in stream(50):
        sw.tick(m)
    status = sw.status_message(stamp=1.0)
    assert status.ticks == 50 and status.active == "dbsoc"
    assert 0 < status.latency_p50_ms <= status.latency_p99_ms
