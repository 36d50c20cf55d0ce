"""The paper's fixed-length observation: K people × (ρ, φ, ρ̇, φ̇, is_target, valid).

DBSoC §III-B, eq. (1): the primary interaction target first, then the others
closest first; K slots, the missing ones all zero with the validity bit 0 (so
an empty slot never looks like a person standing on the robot). The LSTM
baseline reads one such vector per step; GBR reads the last T of them
concatenated (K = 4, T = 5: 4 × 5 × 6 = 120 inputs).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from schemas.messages import Tracks

#: Features of one person, in this order.
PERSON_FEATURES: tuple[str, ...] = ("rho", "phi", "rho_dot", "phi_dot", "is_target", "valid")
N_PERSON = len(PERSON_FEATURES)


def people_features(tracks: Tracks, k: int) -> np.ndarray:
    """(k * 6,) float32: the target first, then the closest others; empty slots zero."""
    out = np.zeros((k, N_PERSON), dtype=np.float32)
    people = sorted(tracks.tracks, key=lambda t: (not t.is_target, t.rho, t.id))
    for slot, t in enumerate(people[:k]):
        out[slot] = (t.rho, t.phi, t.rho_dot, t.phi_dot, float(t.is_target), 1.0)
    return out.reshape(-1)


def episode_features(tracks: Sequence[Tracks], k: int) -> np.ndarray:
    """(T, k * 6) float32: `people_features` of each message."""
    if not tracks:
        return np.zeros((0, k * N_PERSON), dtype=np.float32)
    return np.stack([people_features(m, k) for m in tracks])


def stack_history(frames: np.ndarray, steps: int) -> np.ndarray:
    """(T, F) per-step features → (T, steps * F): the last `steps` of them, oldest first.

    Before the episode's first step the history is empty slots (zeros: every validity
    bit 0), which is also what a policy holds right after `reset()`.
    """
    t, f = frames.shape
    padded = np.concatenate([np.zeros((steps - 1, f), dtype=frames.dtype), frames])
    windows = np.lib.stride_tricks.sliding_window_view(padded, (steps, f))[:, 0]
    return np.ascontiguousarray(windows.reshape(t, steps * f))
