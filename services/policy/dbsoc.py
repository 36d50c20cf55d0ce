"""DBSoC (§III): the tracks painted on a ternary image, three conv layers, two LSTMs.

Per tick: paint the message (painting.py), scale the pixel values 0/1/2 to
0/0.5/1, conv stack (3 × [10 3×3 filters, max-pool 2, ReLU]), LSTM 200, LSTM
100, dense → (v, ω). The LSTM state is carried from `reset()` on; training
gives every step at least `history` = 20 steps of past (training.py).

| field | default | why |
|---|---|---|
| `image` | `PaintConfig()` | 64 × 64 px over ±4 m around the robot (painting.py says why) |
| `filters`, `conv_layers` | 10, 3 | the paper's |
| `lstm` | (200, 100) | the paper's |
| `history` | 20 | the paper's 20 steps (2 s at 10 Hz): the burn-in of every training sequence |
| `dropout` | 0.0 | on each LSTM's outputs while training (a recipe knob, `telesocial tune`) |
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from schemas.messages import Tracks
from services.policy.artifact import ArtifactError
from services.policy.nets import DBSoCNet
from services.policy.painting import PaintConfig, Painter
from services.policy.recurrent import RecurrentPolicy, export_module, restore_module
from services.policy.registry import register
from telesocial.config import ConfigError

#: Pixel values 0, 1, 2 → network input 0, 0.5, 1.
IMAGE_SCALE = 0.5


def check_widths(name: str, widths: tuple[int, ...]) -> None:
    if not widths or any(isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in widths):
        raise ConfigError(name, f"must be a non-empty list of positive integers, got {widths!r}")


def check_dropout(value: float) -> None:
    if not 0.0 <= value < 1.0:
        raise ConfigError("dropout", f"must be in [0, 1), got {value!r}")


def check_conv_stack(image: PaintConfig, filters: int, conv_layers: int) -> None:
    """The conv stack DBSoC and CONV share: filters per layer, and layers that each halve
    the image (max-pool 2) and still leave at least one pixel."""
    if not 1 <= filters <= 256:
        raise ConfigError("filters", f"must be in [1, 256], got {filters!r}")
    if not 1 <= conv_layers or image.size >> conv_layers < 1:
        raise ConfigError(
            "conv_layers",
            f"must be >= 1 and leave >= 1 px of a {image.size} px image, got {conv_layers!r}",
        )


@dataclass(frozen=True)
class DBSoCConfig:
    image: PaintConfig = field(default_factory=PaintConfig)
    filters: int = 10
    conv_layers: int = 3
    lstm: tuple[int, ...] = (200, 100)
    history: int = 20
    dropout: float = 0.0

    def __post_init__(self) -> None:
        check_conv_stack(self.image, self.filters, self.conv_layers)
        check_widths("lstm", self.lstm)
        if not 1 <= self.history <= 1000:
            raise ConfigError("history", f"must be in [1, 1000], got {self.history!r}")
        check_dropout(self.dropout)


def images_to_tensor(batch: np.ndarray) -> torch.Tensor:
    """(..., S, S) uint8 → (..., 1, S, S) float32 scaled to [0, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(batch)).to(torch.float32)
    return x.mul_(IMAGE_SCALE).unsqueeze(-3)


def check_image_normalisation(normalisation: dict[str, Any]) -> None:
    scale = normalisation.get("image_scale", IMAGE_SCALE)
    if scale != IMAGE_SCALE:
        raise ArtifactError(f"normalisation image_scale is {scale!r}, this code uses {IMAGE_SCALE}")


@register("dbsoc")
class DBSoCPolicy(RecurrentPolicy):
    Config = DBSoCConfig
    config: DBSoCConfig

    def __init__(self, config: DBSoCConfig | None = None) -> None:
        self.painter = Painter((config or DBSoCConfig()).image)
        super().__init__(config)

    def build(self) -> nn.Module:
        c = self.config
        return DBSoCNet(c.image.size, c.filters, c.conv_layers, c.lstm, c.dropout)

    def encode(self, messages: Sequence[Tracks]) -> np.ndarray:
        return self.painter.paint_all(messages)  # (T, S, S) uint8

    def to_tensor(self, batch: np.ndarray) -> torch.Tensor:
        return images_to_tensor(batch)  # (B, T, 1, S, S)

    def frame_features(self, x: torch.Tensor) -> torch.Tensor:
        return self.net.encoder(x)  # (N, 1, S, S) → (N, F)

    def step_features(self, x: torch.Tensor) -> torch.Tensor:
        return self.net.encoder.forward_one(x)  # (1, 1, S, S) → (1, F)

    def export(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return export_module(self.net), {"image_scale": IMAGE_SCALE}

    def restore(self, arrays: dict[str, np.ndarray], normalisation: dict[str, Any]) -> None:
        check_image_normalisation(normalisation)
        restore_module(self.net, arrays)
        self.net.eval()
