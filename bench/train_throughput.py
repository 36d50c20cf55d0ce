"""Recurrent training: contiguous sequences (TBPTT + burn-in) vs the paper's 20-step windows.

Side by side in one run, same policy, data, split and optimiser (services/policy/training.py):
1. throughput: a fixed number of optimiser steps in each mode, interleaved, timed; training
   samples (steps with a loss) per second and frames (forward steps) per second.
   Target: TBPTT ≥ 10× the windowed samples per second.
2. quality (unless --no-fit): each mode trained with early stopping on the same
   episodes; the test MSE of each model as served (state carried from the
   episode start, `predict`) and as the paper reads it (each output from the
   last 20 inputs only, `predict_windowed`), and the wall time each took.

Run: .venv/bin/python bench/train_throughput.py --data data/group.mcap [--policy dbsoc]
     [--train-episodes N] [--epochs E] [--batches B] [--no-fit]
torch.set_num_threads(1) and one core, as training runs.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.policy.dataset import load_dataset, split_episodes
from services.policy.recurrent import RecurrentPolicy, build_seeded
from services.policy.registry import create
from services.policy.training import (
    TrainConfig,
    concat_with_pad,
    mse,
    tbptt_sequences,
    windowed_sequences,
)


class _Mode:
    """One training mode's data, net and optimiser, stepped one batch at a time."""

    def __init__(self, name: str, mode: str, episodes: list) -> None:
        self.mode = mode
        self.policy = create(name)
        assert isinstance(self.policy, RecurrentPolicy)
        self.settings = TrainConfig()
        self.policy.net = build_seeded(self.policy.build, 0)
        self.policy.fit_inputs(episodes)
        inputs = [self.policy.encode(e.tracks) for e in episodes]
        self.data, offsets = concat_with_pad(inputs)
        self.labels, _ = concat_with_pad([e.actions.astype(np.float32) for e in episodes])
        lengths = [len(a) for a in inputs]
        rng = np.random.default_rng(0)
        if mode == "windowed":
            self.index, self.mask = windowed_sequences(lengths, offsets, self.policy.history)
            self.size = self.settings.window_batch
        else:
            self.index, self.mask = tbptt_sequences(
                lengths, offsets, self.policy.history, self.settings.seq_len, rng
            )
            self.size = self.settings.batch_size
        self.order = rng.permutation(len(self.index))
        self.optimiser = torch.optim.Adam(self.policy.net.parameters(), lr=self.settings.lr)
        self.policy.net.train()
        self.samples = self.frames = 0
        self.seconds = 0.0

    def step(self, b: int, timed: bool) -> None:
        sel = self.order[(b * self.size) % len(self.order) :][: self.size]
        t0 = time.perf_counter()
        x = self.policy.to_tensor(self.data[self.index[sel]])  # gathering is part of the cost
        y = torch.from_numpy(self.labels[self.index[sel]])
        m = torch.from_numpy(self.mask[sel])
        out, _ = self.policy.net(x)
        loss = ((out - y) ** 2).mean(-1)[m].mean()
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.policy.net.parameters(), self.settings.grad_clip)
        self.optimiser.step()
        if timed:
            self.seconds += time.perf_counter() - t0
            self.samples += int(m.sum())
            self.frames += int(m.numel())

    def report(self, batches: int) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "batches": batches,
            "batch": self.size,
            "samples_per_s": self.samples / self.seconds,
            "frames_per_s": self.frames / self.seconds,
            "frames_per_sample": self.frames / self.samples,
        }


def throughput(name: str, episodes: list, batches: int) -> dict[str, dict[str, Any]]:
    """`batches` optimiser steps per mode, the modes interleaved step by step, so that
    whatever else the machine runs slows both alike; the first two of each are warm-up."""
    modes = {m: _Mode(name, m, episodes) for m in ("windowed", "tbptt")}
    for b in range(batches + 2):
        for mode in modes.values():
            mode.step(b, timed=b >= 2)
    return {m: mode.report(batches) for m, mode in modes.items()}


def fit(
    name: str, train: list, val: list, test: list, mode: str, epochs: int, patience: int, seed: int
) -> dict[str, Any]:
    policy = create(name)
    assert isinstance(policy, RecurrentPolicy)
    settings = TrainConfig(seed=seed, epochs=epochs, patience=patience, mode=mode)  # type: ignore[arg-type]
    started = time.perf_counter()
    info = policy.fit(train, val, settings, lambda line: print("  " + line, flush=True))
    seconds = time.perf_counter() - started
    true = np.concatenate([e.actions for e in test])
    served = np.concatenate([policy.predict(e.tracks) for e in test])
    windowed = np.concatenate(
        [policy.predict_windowed_encoded(policy.encode(e.tracks)) for e in test]
    )
    return {
        "mode": mode,
        "seconds": seconds,
        "epochs": info["epochs"],
        "best_epoch": info["best_epoch"],
        "samples_per_s": info["samples_per_second"],
        "test_mse_served": mse(served, true),
        "test_mse_windowed": mse(windowed, true),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, nargs="+", required=True)
    parser.add_argument("--policy", choices=("dbsoc", "lstm"), default="dbsoc")
    parser.add_argument("--train-episodes", type=int, default=0, help="0: the whole train split")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--patience", type=int, default=5)
    parser.add_argument("--batches", type=int, default=30, help="optimiser steps timed per mode")
    parser.add_argument("--no-fit", action="store_true", help="throughput only")
    parser.add_argument("--seed", type=int, default=0, help="weights and batch order of the fits")
    parser.add_argument(
        "--fit-modes", default="tbptt,windowed", help="which modes to train (comma-separated)"
    )
    parser.add_argument("--core", type=int, default=None, help="pin to this core (the first)")
    ns = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[0] if ns.core is None else ns.core})  # one core
    torch.set_num_threads(1)
    dataset = load_dataset(ns.data)
    split = split_episodes(dataset.keys, seed=0)
    train = dataset.select(split.train)
    if ns.train_episodes:
        train = train[: ns.train_episodes]
    val, test = dataset.select(split.val), dataset.select(split.test)
    print(
        f"{ns.policy}: {len(train)}/{len(val)}/{len(test)} episodes "
        f"({sum(map(len, train))}/{sum(map(len, val))}/{sum(map(len, test))} steps) "
        "train/val/test; 1 thread, 1 core"
    )
    rates = throughput(ns.policy, train, ns.batches)
    ratio = rates["tbptt"]["samples_per_s"] / rates["windowed"]["samples_per_s"]
    print(f"{'mode':<10}{'samples/s':>11}{'frames/s':>10}{'frames/sample':>15}")
    for m, r in rates.items():
        print(
            f"{m:<10}{r['samples_per_s']:>11.0f}{r['frames_per_s']:>10.0f}"
            f"{r['frames_per_sample']:>15.2f}"
        )
    print(f"TBPTT / windowed training samples per second: {ratio:.1f}x")
    report: dict[str, Any] = {"policy": ns.policy, "throughput": rates, "ratio": ratio}
    if not ns.no_fit:
        fits = {}
        for m in ns.fit_modes.split(","):
            print(f"fit {m}:", flush=True)
            fits[m] = fit(ns.policy, train, val, test, m, ns.epochs, ns.patience, ns.seed)
        print(f"{'trained':<10}{'wall s':>8}{'epochs':>8}{'test MSE served':>17}{'windowed':>10}")
        for m, r in fits.items():
            print(
                f"{m:<10}{r['seconds']:>8.0f}{r['epochs']:>8}"
                f"{r['test_mse_served']:>17.5f}{r['test_mse_windowed']:>10.5f}"
            )
        report["fit"] = fits
    print(json.dumps(report))


if __name__ == "__main__":
    main()
