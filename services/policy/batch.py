"""One policy acting for many episodes at once: a forward pass per tick, not per episode.

A closed-loop evaluation steps many episodes together; each still needs its own
history (LSTM state, GBR's last five frames) while the network runs once over
all of them. `batch_actor(policy, slots)` gives a `BatchActor` with `slots`
independent histories:

- recurrent policies (DBSoC, LSTM): the per-step encoder over the batch, one
  `lstm_cell` call per layer on the stacked states of the active slots;
- CONV: one conv-stack pass over the batch's images (it has no memory);
- GBR: per-slot histories, one `predict` over the stacked rows;
- anything else (the hard-coded controller, a plugin): a copy of the policy per
  slot, each called as the live service calls it.

Every path computes what `policy.act` computes for each slot alone (batched
matrix products may differ from the one-row ones in the last float bits; the
tests hold them to 1e-5).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from schemas.messages import Tracks
from services.policy.base import Policy, clip_commands


class BatchActor(Protocol):
    name: str
    artifact: str

    def reset(self, slot: int) -> None:
        """Forget slot `slot`'s history: its next `act` is the first of an episode."""

    def act(self, slots: Sequence[int], tracks: Sequence[Tracks]) -> np.ndarray:
        """(len(slots), 2) commands, one per (slot, tracks message), histories updated."""


class _Named:
    def __init__(self, policy: Policy) -> None:
        self.name = policy.name
        self.artifact = policy.artifact


class CopiesActor(_Named):
    """A copy of the policy per slot: what any Policy supports."""

    def __init__(self, policy: Policy, slots: int) -> None:
        super().__init__(policy)
        self.copies = [policy] + [copy.deepcopy(policy) for _ in range(slots - 1)]
        for p in self.copies:
            p.reset()

    def reset(self, slot: int) -> None:
        self.copies[slot].reset()

    def act(self, slots: Sequence[int], tracks: Sequence[Tracks]) -> np.ndarray:
        out = [self.copies[s].act(t) for s, t in zip(slots, tracks, strict=True)]
        return np.array(out, dtype=np.float64).reshape(-1, 2)


class RecurrentActor(_Named):
    """DBSoC and LSTM: stacked LSTM states, one step over the active slots."""

    def __init__(self, policy: Policy, slots: int) -> None:
        super().__init__(policy)
        self.policy = policy
        self.state = policy.head.zero_state(slots)  # type: ignore[attr-defined]

    def reset(self, slot: int) -> None:
        for h, c in self.state:
            h[slot] = 0.0
            c[slot] = 0.0

    def act(self, slots: Sequence[int], tracks: Sequence[Tracks]) -> np.ndarray:
        import torch

        p = self.policy
        with torch.inference_mode():
            x = p.to_tensor(p.encode(list(tracks))[:, None])[:, 0]  # type: ignore[attr-defined]
            features = p.step_features(x)  # type: ignore[attr-defined]  # the serving path
            index = torch.as_tensor(list(slots), dtype=torch.long)
            state = [(h[index], c[index]) for h, c in self.state]
            out, new = p.head.step(features, state)  # type: ignore[attr-defined]
            for (h, c), (nh, nc) in zip(self.state, new, strict=True):
                h[index] = nh
                c[index] = nc
        return clip_commands(out.numpy())


class ConvActor(_Named):
    """CONV: no memory, one conv pass over the batch."""

    def __init__(self, policy: Policy, slots: int) -> None:
        super().__init__(policy)
        self.policy = policy

    def reset(self, slot: int) -> None:
        pass

    def act(self, slots: Sequence[int], tracks: Sequence[Tracks]) -> np.ndarray:
        import torch

        from services.policy.dbsoc import images_to_tensor

        p = self.policy
        with torch.inference_mode():
            images = images_to_tensor(p.painter.paint_all(list(tracks)))  # type: ignore[attr-defined]
            out = p.net(images, one=True)  # type: ignore[attr-defined]  # the serving path
        return clip_commands(out.numpy())


class GbrActor(_Named):
    """GBR: a history of the last `steps` frames per slot, one predict over the rows."""

    def __init__(self, policy: Policy, slots: int) -> None:
        super().__init__(policy)
        self.policy = policy
        cfg = policy.config
        from services.policy.features import N_PERSON

        self.history = np.zeros((slots, cfg.steps, cfg.k * N_PERSON), np.float32)

    def reset(self, slot: int) -> None:
        self.history[slot] = 0.0

    def act(self, slots: Sequence[int], tracks: Sequence[Tracks]) -> np.ndarray:
        from services.policy.features import people_features

        index = np.asarray(slots)
        h = self.history
        h[index, :-1] = h[index, 1:]
        k = self.policy.config.k
        h[index, -1] = np.stack([people_features(t, k) for t in tracks])
        rows = h[index].reshape(len(index), -1)
        return clip_commands(self.policy.trees.predict(rows))  # type: ignore[attr-defined]


def batch_actor(policy: Policy, slots: int) -> BatchActor:
    """The fastest `BatchActor` for `policy` with `slots` independent histories."""
    if slots < 1:
        raise ValueError(f"slots must be at least 1, got {slots}")
    if policy.name in ("dbsoc", "lstm") and hasattr(policy, "head"):
        return RecurrentActor(policy, slots)
    if policy.name == "conv" and hasattr(policy, "painter"):
        return ConvActor(policy, slots)
    if policy.name == "gbr" and hasattr(policy, "trees"):
        return GbrActor(policy, slots)
    return CopiesActor(policy, slots)
