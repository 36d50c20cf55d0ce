"""Training loops shared by the neural policies, and their settings.

Recurrent models (DBSoC, LSTM) train on contiguous sequences with truncated
backpropagation through time and a burn-in, not on one 20-step window per sample:

- Each epoch tiles every training episode with sequences of `history + seq_len`
  steps. The first `history` steps of a sequence are burn-in (inputs only, no
  loss): they give every step with a loss at least `history` steps of past, the
  paper's 20. The loss is on the next `seq_len` steps, so one forward pass of
  `history + seq_len` frames yields `seq_len` training samples, where the
  windowed way spends 20 frames on each. The episode's first sequence starts at
  its first step with the loss from there (a fresh LSTM at an episode start is
  exactly what `reset()` gives at run time). The tiling's phase is drawn anew
  every epoch, and every step of every episode gets its loss exactly once.
- The state starts at zero in every sequence and gradients are cut there: that
  is the truncation. At run time the state is carried from `reset()` on.

`mode="windowed"` is the paper's way, kept for bench/train_throughput.py: one
sample per step t >= history - 1, a window of the last `history` inputs from a
zero state, the loss on its last output.

Loss: MSE on (v, ω) in their own units (m/s, rad/s), averaged over both, the
metric Table I reports. Adam. Early stopping on the validation episodes' MSE,
computed by the policy's own offline evaluation (the serving semantics); the
best epoch's weights are kept.

The settings (TrainConfig, field by field) are in services/policy/train_config.py.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from services.policy.train_config import Log, TrainConfig


def mse(pred: np.ndarray, target: np.ndarray) -> float:
    """Mean over steps and both outputs of the squared error."""
    if len(target) == 0:
        return math.nan
    return float(np.mean((np.asarray(pred, np.float64) - np.asarray(target, np.float64)) ** 2))


def concat_with_pad(arrays: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """All episodes in one array with one zero row after them (the pad index), and
    the offset of each episode."""
    lengths = np.array([len(a) for a in arrays], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    pad = np.zeros((1, *arrays[0].shape[1:]), dtype=arrays[0].dtype)
    return np.concatenate([*arrays, pad]), offsets


def tbptt_sequences(
    lengths: Sequence[int],
    offsets: np.ndarray,
    history: int,
    seq_len: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """(index, mask), each (S, history + seq_len): rows into the concatenated array
    (the pad row past an episode's end) and where the loss is (module docstring)."""
    width = history + seq_len
    pad = int(offsets[-1] + lengths[-1]) if len(lengths) else 0
    cols = np.arange(width)
    index_rows: list[np.ndarray] = []
    mask_rows: list[np.ndarray] = []
    for n, off in zip(lengths, offsets, strict=True):
        # First loss step of the first burnt-in sequence: in (history, history + seq_len].
        first = history + seq_len - int(rng.integers(0, seq_len))
        starts = [0, *range(first, n, seq_len)]
        for k, s in enumerate(starts):
            begin = 0 if k == 0 else s - history
            pos = begin + cols
            inside = pos < n
            loss_from = 0 if k == 0 else s
            loss_to = first if k == 0 else s + seq_len
            mask = inside & (pos >= loss_from) & (pos < loss_to)
            if not mask.any():
                continue
            index_rows.append(np.where(inside, off + pos, pad))
            mask_rows.append(mask)
    return np.stack(index_rows), np.stack(mask_rows)


def windowed_sequences(
    lengths: Sequence[int], offsets: np.ndarray, history: int
) -> tuple[np.ndarray, np.ndarray]:
    """(index, mask), each (S, history): one window per step t >= history - 1, the loss
    on its last step only (the paper's way)."""
    index_rows = []
    for n, off in zip(lengths, offsets, strict=True):
        ends = np.arange(history - 1, n)
        index_rows.append(off + ends[:, None] - np.arange(history - 1, -1, -1)[None, :])
    index = np.concatenate(index_rows)
    mask = np.zeros(index.shape, dtype=bool)
    mask[:, -1] = True
    return index, mask


@dataclass
class _Stopper:
    patience: int
    best: float = math.inf
    best_epoch: int = 0
    bad: int = 0
    state: dict[str, torch.Tensor] | None = None

    def update(self, epoch: int, value: float, net: nn.Module) -> bool:
        """Record one epoch's validation value; True when it is time to stop."""
        if value < self.best:
            self.best, self.best_epoch, self.bad = value, epoch, 0
            self.state = copy.deepcopy(net.state_dict())
        else:
            self.bad += 1
        return self.bad >= self.patience


def _run_epochs(
    net: nn.Module,
    batches: Callable[[np.random.Generator], list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]],
    forward: Callable[[torch.Tensor], torch.Tensor],
    validate: Callable[[], float],
    settings: TrainConfig,
    log: Log,
    label: str,
    output_scale: torch.Tensor | None = None,
) -> dict[str, Any]:
    """The loop: Adam on masked MSE, validation per epoch, early stopping, time cap.
    `output_scale` (2,): the loss on (v, ω) each divided by it (standardised outputs)."""
    rng = np.random.default_rng(settings.seed)
    if settings.weight_decay:
        optimiser: torch.optim.Optimizer = torch.optim.AdamW(
            net.parameters(), lr=settings.lr, weight_decay=settings.weight_decay
        )
    else:
        optimiser = torch.optim.Adam(net.parameters(), lr=settings.lr)
    schedule = _schedule(optimiser, settings)
    stopper = _Stopper(settings.patience)
    history: list[dict[str, float]] = []
    started = time.perf_counter()
    train_seconds = 0.0
    samples = 0
    steps = 0  # optimiser steps: what a same-budget control (dagger --mode control) matches
    stop_reason = f"the epoch cap of {settings.epochs}"
    epoch = 0
    for epoch in range(1, settings.epochs + 1):
        net.train()
        t0 = time.perf_counter()
        total, count = 0.0, 0
        for x, y, mask in batches(rng):
            out = forward(x)
            err = ((out - y) ** 2).mean(-1)[mask]  # (n,) masked steps
            if output_scale is None:
                loss = err.mean()
            else:
                loss = (((out - y) / output_scale) ** 2).mean(-1)[mask].mean()
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), settings.grad_clip)
            optimiser.step()
            steps += 1
            total += float(err.detach().sum())
            count += int(err.numel())
        epoch_seconds = time.perf_counter() - t0
        train_seconds += epoch_seconds
        samples += count
        net.eval()
        val = validate()
        elapsed = time.perf_counter() - started
        history.append(
            {
                "epoch": epoch,
                "train_loss": total / max(count, 1),
                "val_mse": val,
                "seconds": round(elapsed, 2),
            }
        )
        stop = stopper.update(epoch, val, net)
        if isinstance(schedule, torch.optim.lr_scheduler.ReduceLROnPlateau):
            schedule.step(val)
        elif schedule is not None:
            schedule.step()
        log(
            f"train {label}: epoch {epoch}/{settings.epochs} loss {total / max(count, 1):.5f} "
            f"val {val:.5f} (best {stopper.best:.5f} @ {stopper.best_epoch}) "
            f"{count / max(epoch_seconds, 1e-9):.0f} samples/s, {elapsed:.0f} s"
        )
        if stop:
            stop_reason = f"early stop: no better validation MSE for {settings.patience} epochs"
            break
        # Stop before an epoch that would end past the cap, not after it: the last
        # epoch's wall time (training and validation) is the estimate of the next one.
        last_epoch = time.perf_counter() - t0
        if settings.max_minutes and elapsed + last_epoch > settings.max_minutes * 60:
            stop_reason = f"the time cap of {settings.max_minutes:g} min (--max-minutes)"
            break
    # Why it ended, on screen: a cap cutting training short must not hide in the manifest.
    log(
        f"train {label}: stopped after epoch {epoch}: {stop_reason}; "
        f"keeping epoch {stopper.best_epoch} (val {stopper.best:.5f})"
    )
    if stopper.state is not None:
        net.load_state_dict(stopper.state)
    net.eval()
    return {
        "epochs": epoch,
        "best_epoch": stopper.best_epoch,
        "best_val_mse": stopper.best,
        "stopped": stop_reason,
        "seconds": round(time.perf_counter() - started, 2),
        "train_seconds": round(train_seconds, 2),
        "gradient_steps": steps,
        "samples_per_second": round(samples / max(train_seconds, 1e-9), 1),
        "history": history,
    }


def _schedule(optimiser: torch.optim.Optimizer, settings: TrainConfig) -> Any:
    """The learning-rate schedule of `settings`, stepped once an epoch (None: constant)."""
    if settings.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=settings.epochs)
    if settings.lr_schedule == "plateau":
        return torch.optim.lr_scheduler.ReduceLROnPlateau(optimiser, factor=0.5, patience=2)
    return None


def loss_scale(settings: TrainConfig, labelled: np.ndarray) -> torch.Tensor | None:
    """The training labels' std per output, when the settings standardise outputs."""
    if not settings.standardise_outputs:
        return None
    std = np.asarray(labelled, np.float64).std(0)
    return torch.as_tensor(np.where(std < 1e-6, 1.0, std), dtype=torch.float32)


def fit_sequences(
    net: nn.Module,
    forward: Callable[[torch.Tensor], torch.Tensor],
    inputs: Sequence[np.ndarray],
    targets: Sequence[np.ndarray],
    to_tensor: Callable[[np.ndarray], torch.Tensor],
    validate: Callable[[], float],
    history_steps: int,
    settings: TrainConfig,
    log: Log,
    label: str,
    samples: Sequence[np.ndarray] | None = None,
) -> dict[str, Any]:
    """Train a sequence model (B, T, ...) → (B, T, 2) on per-episode arrays.

    `inputs[i]` is (T_i, ...) of episode i, `targets[i]` its (T_i, 2); `to_tensor`
    turns a gathered numpy batch (B, T, ...) into the net's input. `samples[i]`, a
    (T_i,) bool, restricts the loss to those steps (a split by windows: the others
    are another part's samples, run through as inputs only).
    """
    data, offsets = concat_with_pad(inputs)
    labels, _ = concat_with_pad([np.asarray(t, np.float32) for t in targets])
    allowed = None
    if samples is not None:
        allowed, _ = concat_with_pad([np.asarray(m, bool) for m in samples])
    lengths = [len(a) for a in inputs]
    if settings.mode == "windowed":
        fixed = windowed_sequences(lengths, offsets, history_steps)
        batch = settings.window_batch
    else:
        batch = settings.batch_size

    def batches(rng: np.random.Generator) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        if settings.mode == "windowed":
            index, mask = fixed
        else:
            index, mask = tbptt_sequences(lengths, offsets, history_steps, settings.seq_len, rng)
        if allowed is not None:
            mask = mask & allowed[index]
            keep = mask.any(1)
            index, mask = index[keep], mask[keep]
        order = rng.permutation(len(index))
        out = []
        for b in range(0, len(order), batch):
            sel = order[b : b + batch]
            out.append(
                (
                    _Lazy(data, index[sel], to_tensor),
                    torch.from_numpy(labels[index[sel]]),
                    torch.from_numpy(mask[sel]),
                )
            )
        return out

    def run(x: torch.Tensor) -> torch.Tensor:
        return forward(x.materialise() if isinstance(x, _Lazy) else x)

    used = labels[:-1] if allowed is None else labels[:-1][allowed[:-1]]
    scale = loss_scale(settings, used)
    return _run_epochs(net, batches, run, validate, settings, log, label, scale)  # type: ignore[arg-type]


class _Lazy:
    """A batch gathered only when the loop reaches it (an epoch's batches of images
    would not all fit in memory at once)."""

    def __init__(
        self, data: np.ndarray, index: np.ndarray, to_tensor: Callable[[np.ndarray], torch.Tensor]
    ) -> None:
        self.data, self.index, self.to_tensor = data, index, to_tensor

    def materialise(self) -> torch.Tensor:
        return self.to_tensor(self.data[self.index])


def fit_frames(
    net: nn.Module,
    inputs: Sequence[np.ndarray],
    targets: Sequence[np.ndarray],
    to_tensor: Callable[[np.ndarray], torch.Tensor],
    validate: Callable[[], float],
    settings: TrainConfig,
    log: Log,
    label: str,
) -> dict[str, Any]:
    """Train a memoryless model (N, ...) → (N, 2) on shuffled single frames."""
    data = np.concatenate(inputs)
    labels = np.concatenate([np.asarray(t, np.float32) for t in targets])

    def batches(rng: np.random.Generator) -> list[tuple[object, torch.Tensor, torch.Tensor]]:
        order = rng.permutation(len(data))
        out: list[tuple[object, torch.Tensor, torch.Tensor]] = []
        for b in range(0, len(order), settings.frame_batch):
            sel = np.sort(order[b : b + settings.frame_batch])
            out.append(
                (
                    _Lazy(data, sel, to_tensor),
                    torch.from_numpy(labels[sel]),
                    torch.ones(len(sel), dtype=torch.bool),
                )
            )
        return out

    def run(x: _Lazy) -> torch.Tensor:
        return net(x.materialise())

    scale = loss_scale(settings, labels)
    return _run_epochs(net, batches, run, validate, settings, log, label, scale)  # type: ignore[arg-type]
