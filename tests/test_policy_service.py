"""The real policy service as a subprocess on a loopback router: swaps under a 10 Hz
stream without a missed tick, and bad requests that get a clear error and change nothing."""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from bench.policy_swap import (
    run_live,
    start_service,
    stop_service,
    synthetic_tracks,
    wait_until_serving,
    write_untrained_artifact,
)
from schemas.messages import Header, Tracks, Twist
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import LOADED

SWAPS = 20


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("models")
    for name in ("dbsoc", "lstm"):
        write_untrained_artifact(name, root / f"{name}-group")
    return root


def test_swaps_at_10_hz_miss_no_tick_and_leave_no_gap(router: str, model_dir: Path) -> None:
    result = run_live(router, model_dir, SWAPS, rate=10.0, robot="swaptest")
    summary = result.summary()
    print(f"\n{SWAPS} swaps: {summary}")
    assert not result.errors, result.errors
    assert summary["swaps"] == SWAPS
    assert summary["missed_ticks"] == 0
    # Gaps the input itself had (the publisher's timer slips on a loaded machine) are not
    # the service's; a gap the service added over 0.5 period would be.
    added = result.policy_gaps()
    assert not (added > 0.5 * LOADED * 0.1).any(), (summary, added.max())
    # Kept-warm swaps wait at most for the next tick (100 ms) plus transport
    # (bench/policy_swap.py measures them).
    assert summary["latency_kept_warm"]["max_ms"] < (100 + 50) * LOADED


def test_bad_requests_get_clear_errors_and_change_nothing(
    router: str, model_dir: Path, tmp_path: Path
) -> None:
    corrupt = tmp_path / "corrupt"
    shutil.copytree(model_dir / "dbsoc-group", corrupt)
    weights = corrupt / "weights.npz"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    weights.write_bytes(bytes(data))
    proc = start_service(router, "errbot", model_dir)
    args = ZenohArgs(mode="client", connect=[router], robot="errbot")
    try:
        with Node("tester", args, handle_signals=False, announce=False) as node:
            wait_until_serving(node, proc)
            commands = node.subscribe("policy/cmd_vel", capacity=256)
            for i in range(5):
                node.publish("perception/tracks", synthetic_tracks(i, 10.0 + i))
                time.sleep(0.05)

            def ask(request: dict) -> dict:
                replies = node.query("policy/control", request, timeout=20.0)
                assert len(replies) == 1
                return {"ok": replies[0].ok, **replies[0].data}

            cases = {
                "content hash mismatch": {"op": "use", "policy": f"dbsoc@{corrupt}"},
                "no artifact": {"op": "use", "policy": "dbsoc@nowhere"},
                "mismatched": {"op": "use", "policy": "dbsoc@lstm-group"},
                "unknown policy": {"op": "use", "policy": "nosuch"},
                "no artifact 'x'": {"op": "use", "policy": "hardcoded@x"},
                "unknown op": {"op": "dance"},
                "needs 'policy'": {"op": "use"},
                "unknown request field": {"op": "status", "polcy": "dbsoc"},
                "non-empty string": {"op": "shadow", "policy": 3},
                "no shadow": {"op": "promote"},
            }
            for expected, request in cases.items():
                reply = ask(request)
                assert not reply["ok"] and expected in reply["error"], (request, reply)
            status = ask({"op": "status"})
            assert status["active"] == "hardcoded" and status["swaps"] == 0
            listing = ask({"op": "list"})
            assert {a["policy"] for a in listing["artifacts"]} == {"dbsoc", "lstm"}
            assert {p["name"] for p in listing["policies"]} >= {"hardcoded", "dbsoc", "lstm"}
            # Commands never stopped, all from hardcoded.
            node.publish("perception/tracks", synthetic_tracks(9, 20.0))
            time.sleep(0.3)
            got = commands.inbox.drain()
            assert got
            # A good request still works afterwards: by hash prefix, then shadow + promote.
            dbsoc_hash = next(a for a in listing["artifacts"] if a["policy"] == "dbsoc")
            reply = ask(
                {"op": "shadow", "policy": f"dbsoc@{dbsoc_hash['content_hash'][:8]}", "wait": False}
            )
            assert reply["ok"] and reply["pending"]
            for i in range(20):
                node.publish("perception/tracks", synthetic_tracks(20 + i, 30.0 + i))
                time.sleep(0.05)
            status = ask({"op": "status"})
            assert status["shadow"] == "dbsoc", status
            reply = ask({"op": "promote", "wait": False})
            assert reply["ok"] and reply["pending"], reply
            for i in range(3):
                node.publish("perception/tracks", synthetic_tracks(40 + i, 50.0 + i))
                time.sleep(0.05)
            status = ask({"op": "status"})
            assert status["active"] == "dbsoc" and status["swaps"] == 1, status
            assert status["shadow"] == ""
            stats = [r.data for r in node.query("node/policy/stats") if r.ok]
            assert stats and stats[0]["counters"]["control_errors"] == len(cases)
    finally:
        stop_service(proc)


def test_cli_requests_and_config_flags() -> None:
    import argparse

    from services.policy.__main__ import PolicyServiceConfig, add_args, config_from_args
    from services.policy.control_cli import add_policy_args, request_of
    from telesocial.config import ConfigError

    parser = argparse.ArgumentParser()
    add_policy_args(parser)
    assert request_of(parser.parse_args(["use", "dbsoc@models/x"])) == {
        "op": "use",
        "policy": "dbsoc@models/x",
        "wait": True,
    }
    assert request_of(parser.parse_args(["shadow", "--stop"])) == {"op": "shadow", "policy": None}
    assert request_of(parser.parse_args(["promote"])) == {"op": "promote"}
    with pytest.raises(ValueError, match="needs NAME"):
        request_of(parser.parse_args(["use"]))
    service = argparse.ArgumentParser()
    add_args(service)
    config = config_from_args(service.parse_args(["--policy", "dbsoc", "--model-dir", "m"]))
    assert (config.policy, config.artifact, config.model_dir) == ("dbsoc", "", "m")
    assert PolicyServiceConfig().policy == "hardcoded"
    with pytest.raises(ConfigError, match="policy"):
        PolicyServiceConfig(policy="dbsoc@x")


def test_start_falls_back_to_hardcoded_without_an_artifact(tmp_path: Path) -> None:
    from services.policy.__main__ import PolicyServiceConfig, initial_policy

    policy, error = initial_policy(PolicyServiceConfig(policy="dbsoc", model_dir=str(tmp_path)))
    assert policy.name == "hardcoded" and "no dbsoc artifact" in error
    write_untrained_artifact("dbsoc", tmp_path / "d")
    policy, error = initial_policy(PolicyServiceConfig(policy="dbsoc", model_dir=str(tmp_path)))
    assert policy.name == "dbsoc" and policy.artifact and not error


def _overflow_on_people(arrays: dict[str, np.ndarray]) -> None:
    """First conv weights near float32's maximum: an empty image gives the biases (finite,
    so the swap validates), a painted person overflows to ±inf and the next conv's mixed
    signs make NaN — a policy that starts failing when someone walks in."""
    arrays["encoder.convs.0.weight"][...] = 3e38


def test_a_policy_that_starts_failing_falls_back_within_the_tick(
    router: str, tmp_path: Path
) -> None:
    broken = tmp_path / "dbsoc-broken"
    write_untrained_artifact("dbsoc", broken, edit=_overflow_on_people)
    proc = start_service(router, "fallbot", tmp_path)
    args = ZenohArgs(mode="client", connect=[router], robot="fallbot")
    try:
        with Node("tester", args, handle_signals=False, announce=False) as node:
            wait_until_serving(node, proc)
            commands: list[Twist] = []
            events: list[str] = []
            node.subscribe("policy/cmd_vel", commands.append, capacity=256)
            node.subscribe("trial/event", lambda e: events.append(e.kind), capacity=64)
            stamp = iter(100.0 + 0.1 * i for i in range(1000))

            def tick(people: bool) -> Twist:
                """One tracks message; the command that answers it."""
                s = next(stamp)
                msg = synthetic_tracks(0, s) if people else Tracks(header=Header(stamp=s))
                node.publish("perception/tracks", msg)
                end = time.monotonic() + 10
                while time.monotonic() < end:
                    got = [c for c in list(commands) if c.header.stamp == s]
                    if got:
                        return got[0]
                    time.sleep(0.005)
                raise AssertionError(f"no command for tracks stamped {s}")

            for _ in range(25):  # history for the warm-up: an empty room
                tick(people=False)
            request = {"op": "use", "policy": f"dbsoc@{broken}", "wait": False}
            reply = node.query("policy/control", request, 30)
            assert reply and reply[0].ok and reply[0].data["pending"], reply
            # The swap lands at a tick boundary once loaded and validated on the empty room.
            for _ in range(200):
                if tick(people=False).policy == "dbsoc":
                    break
            assert [tick(people=False).policy for _ in range(5)] == ["dbsoc"] * 5
            first = tick(people=True)  # NaN from dbsoc: this very tick is hardcoded's
            assert first.policy == "hardcoded"
            assert math.isfinite(first.v) and math.isfinite(first.omega)
            assert [tick(people=True).policy for _ in range(5)] == ["hardcoded"] * 5
            time.sleep(0.3)
            assert "swap" in events and events.count("fallback") == 1, events
            status = node.query("policy/control", {"op": "status"})[0].data
            assert status["active"] == "hardcoded" and status["fallbacks"] == 1, status
            assert status["errors"] >= 1
    finally:
        stop_service(proc)


def test_a_bare_policy_name_takes_the_newest_artifact_of_the_task(tmp_path: Path) -> None:
    from services.policy.catalog import Spec, resolve_artifact

    write_untrained_artifact("lstm", tmp_path / "lstm-group", "group", created="2026-01-01")
    write_untrained_artifact("lstm", tmp_path / "lstm-follow", "follow", created="2026-02-01")
    write_untrained_artifact("lstm", tmp_path / "old-group", "group", created="2025-01-01")
    spec = Spec("lstm", None)
    assert resolve_artifact(spec, tmp_path, "group") == tmp_path / "lstm-group"
    assert resolve_artifact(spec, tmp_path, "follow") == tmp_path / "lstm-follow"
    # No task, or none of that task: the newest of all.
    assert resolve_artifact(spec, tmp_path) == tmp_path / "lstm-follow"
    assert resolve_artifact(spec, tmp_path, "approach") == tmp_path / "lstm-follow"
