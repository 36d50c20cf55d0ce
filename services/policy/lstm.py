"""The LSTM baseline (§IV): no image, no convolution; the K = 4 people's features
(ρ, φ, ρ̇, φ̇, is_target, valid; features.py) through DBSoC's LSTM 200 → LSTM 100 →
dense stack, state carried from `reset()`.

Inputs are standardised with the training set's per-feature mean and standard
deviation (stored in the artifact's normalisation; a constant feature gets
std 1), so that radians, metres and bits meet the LSTM on one scale.

| field | default | why |
|---|---|---|
| `k` | 4 | the paper's K |
| `lstm` | (200, 100) | DBSoC's, so that only the input differs |
| `history` | 20 | DBSoC's |
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from schemas.messages import Tracks
from services.policy.artifact import ArtifactError
from services.policy.dbsoc import check_dropout, check_widths
from services.policy.features import N_PERSON, episode_features
from services.policy.nets import LSTMNet
from services.policy.recurrent import RecurrentPolicy, export_module, restore_module
from services.policy.registry import register
from telesocial.config import ConfigError

#: Below this a feature's standard deviation counts as zero (the feature is constant).
MIN_STD = 1e-6


@dataclass(frozen=True)
class LSTMConfig:
    k: int = 4
    lstm: tuple[int, ...] = (200, 100)
    history: int = 20
    dropout: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= self.k <= 64:
            raise ConfigError("k", f"must be in [1, 64], got {self.k!r}")
        check_widths("lstm", self.lstm)
        if not 1 <= self.history <= 1000:
            raise ConfigError("history", f"must be in [1, 1000], got {self.history!r}")
        check_dropout(self.dropout)


def standardiser(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) per column, float32; std 1 where a column is constant."""
    mean = frames.mean(0).astype(np.float32)
    std = frames.std(0).astype(np.float32)
    return mean, np.where(std < MIN_STD, 1.0, std).astype(np.float32)


def normalisation_arrays(
    normalisation: dict[str, Any], width: int
) -> tuple[np.ndarray, np.ndarray]:
    try:
        mean = np.asarray(normalisation["feature_mean"], dtype=np.float32)
        std = np.asarray(normalisation["feature_std"], dtype=np.float32)
    except (KeyError, TypeError, ValueError) as exc:
        raise ArtifactError(f"normalisation needs feature_mean and feature_std: {exc}") from None
    if mean.shape != (width,) or std.shape != (width,):
        raise ArtifactError(
            f"normalisation has {mean.shape[0] if mean.ndim else 0} features, "
            f"the config makes {width}"
        )
    if not (np.isfinite(mean).all() and np.isfinite(std).all() and (std > 0).all()):
        raise ArtifactError("normalisation holds a non-finite mean or a non-positive std")
    return mean, std


@register("lstm")
class LSTMPolicy(RecurrentPolicy):
    Config = LSTMConfig
    config: LSTMConfig

    def __init__(self, config: LSTMConfig | None = None) -> None:
        width = (config or LSTMConfig()).k * N_PERSON
        self.mean = np.zeros(width, dtype=np.float32)
        self.std = np.ones(width, dtype=np.float32)
        super().__init__(config)

    @property
    def width(self) -> int:
        return self.config.k * N_PERSON

    def build(self) -> nn.Module:
        return LSTMNet(self.width, self.config.lstm, self.config.dropout)

    def fit_inputs(self, train: Sequence[Any]) -> None:
        self.mean, self.std = standardiser(
            np.concatenate([episode_features(e.tracks, self.config.k) for e in train])
        )

    def encode(self, messages: Sequence[Tracks]) -> np.ndarray:
        return (episode_features(messages, self.config.k) - self.mean) / self.std  # (T, F)

    def to_tensor(self, batch: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(batch, dtype=np.float32))

    def frame_features(self, x: torch.Tensor) -> torch.Tensor:
        return x

    def export(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return export_module(self.net), {
            "feature_mean": self.mean.tolist(),
            "feature_std": self.std.tolist(),
        }

    def restore(self, arrays: dict[str, np.ndarray], normalisation: dict[str, Any]) -> None:
        self.mean, self.std = normalisation_arrays(normalisation, self.width)
        restore_module(self.net, arrays)
        self.net.eval()
