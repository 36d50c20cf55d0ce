"""Policy inference per tick on one core: p50 / p99 of `act(tracks)` (target: DBSoC p99 ≤ 3 ms).

Side by side in one run, on the same real `perception/tracks` messages (a short
lockstep collection, or --data FILE.mcap):
- every policy's `act` as served (loaded from --artifacts/<policy>-<task> when
  there, else untrained: the cost does not depend on the weights);
- the naive DBSoC serving path as the baseline: paint, the batch conv path and
  `nn.LSTM` on a length-1 sequence with the state passed in, i.e. what calling
  the training-time modules once per tick costs.
torch.set_num_threads(1) and the process pinned to one core. Wall time and the thread's
CPU time per call are both reported: on a shared machine a wall-time p99 also
measures the other processes that preempt this one.

Run: .venv/bin/python bench/policy_inference.py [--ticks 3000] [--artifacts data/artifacts]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from schemas.messages import Tracks


def messages(data: Path | None, ticks: int) -> list[Tracks]:
    """`ticks` tracks messages: from `data`, else from a short group-task lockstep run."""
    from evaluation.lockstep import LockstepRunner
    from schemas.mcap_io import McapWriter, read_messages

    source: Path | io.BytesIO
    if data is None:
        source = io.BytesIO()
        with McapWriter(source) as writer:
            LockstepRunner("group", seed=5, writer=writer).run(min(ticks, 1200))
        source.seek(0)
    else:
        source = data
    out = [r.message for r in read_messages(source, ["perception/tracks"])]
    return [out[i % len(out)] for i in range(ticks)]  # type: ignore[misc]


def latencies(
    act: Callable[[Tracks], object], reset: Callable[[], None], msgs: list[Tracks]
) -> tuple[np.ndarray, np.ndarray]:
    """(wall ms, CPU ms) of each call. On a shared machine the wall time includes being
    preempted by other processes; the thread's CPU time is what the call itself costs."""
    reset()
    for m in msgs[:100]:  # warm-up: lazy inits, caches
        act(m)
    reset()
    wall = np.empty(len(msgs))
    cpu = np.empty(len(msgs))
    clock, cpu_clock = time.perf_counter, time.thread_time
    for i, m in enumerate(msgs):
        t0, c0 = clock(), cpu_clock()
        act(m)
        wall[i], cpu[i] = clock() - t0, cpu_clock() - c0
    return wall * 1e3, cpu * 1e3


def naive_dbsoc(policy: object) -> tuple[Callable[[Tracks], object], Callable[[], None]]:
    """The DBSoC net called per tick through its training-time modules."""
    from services.policy.dbsoc import images_to_tensor

    net = policy.net  # type: ignore[attr-defined]
    painter = policy.painter  # type: ignore[attr-defined]
    state: list = [None]

    @torch.inference_mode()
    def act(tracks: Tracks) -> object:
        x = images_to_tensor(painter.paint(tracks)[None, None])  # (1, 1, 1, S, S)
        out, state[0] = net(x, state[0])
        return out[0, 0].tolist()

    def reset() -> None:
        state[0] = None

    return act, reset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--data", type=Path, default=None, help="tracks from this .mcap")
    parser.add_argument("--artifacts", type=Path, default=Path("data/artifacts"))
    parser.add_argument("--task", default="group")
    parser.add_argument("--core", type=int, default=None, help="pin to this core (the first)")
    ns = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[0] if ns.core is None else ns.core})  # one core
    torch.set_num_threads(1)
    from services.policy.registry import create, known_policies, load_artifact

    msgs = messages(ns.data, ns.ticks)
    people = np.mean([len(m.tracks) for m in msgs])
    results: dict[str, dict[str, float | str]] = {}
    print(f"{len(msgs)} ticks, {people:.1f} tracks a message, 1 thread, 1 core")
    print(f"{'':<22}{'--- wall ms ---':>27}{'--- CPU ms ---':>18}")
    print(f"{'policy':<22}{'p50':>9}{'p99':>9}{'max':>9}{'p50':>9}{'p99':>9}  weights")
    for name in known_policies():
        path = ns.artifacts / f"{name}-{ns.task}"
        policy = load_artifact(path) if (path / "manifest.json").exists() else create(name)
        variants = [(name, policy.act, policy.reset)]
        if name == "dbsoc":
            variants.append(("dbsoc naive (baseline)", *naive_dbsoc(policy)))
        for label, act, reset in variants:
            wall, cpu = latencies(act, reset, msgs)
            results[label] = {
                "p50_ms": float(np.percentile(wall, 50)),
                "p99_ms": float(np.percentile(wall, 99)),
                "max_ms": float(wall.max()),
                "mean_ms": float(wall.mean()),
                "cpu_p50_ms": float(np.percentile(cpu, 50)),
                "cpu_p99_ms": float(np.percentile(cpu, 99)),
                "weights": policy.artifact[:12] or "untrained",
            }
            r = results[label]
            print(
                f"{label:<22}{r['p50_ms']:>9.3f}{r['p99_ms']:>9.3f}{r['max_ms']:>9.3f}"
                f"{r['cpu_p50_ms']:>9.3f}{r['cpu_p99_ms']:>9.3f}  {r['weights']}"
            )
    print(json.dumps({"ticks": len(msgs), "tracks_per_message": people, **results}))


if __name__ == "__main__":
    main()
