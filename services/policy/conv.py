"""The CONV baseline (§IV): DBSoC's image and conv stack with no memory.

Each tick's image alone goes through the conv stack and two dense ReLU layers
as wide as DBSoC's LSTMs (200, 100), then → (v, ω): the ablation removes the
recurrence and keeps the capacity. Trained on shuffled single frames.

| field | default | why |
|---|---|---|
| `image` | `PaintConfig()` | DBSoC's |
| `filters`, `conv_layers` | 10, 3 | DBSoC's |
| `dense` | (200, 100) | the widths of DBSoC's LSTMs |
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from schemas.messages import Tracks
from services.policy.base import LearnedPolicy, Log, clip_command, clip_commands
from services.policy.dbsoc import (
    IMAGE_SCALE,
    check_conv_stack,
    check_image_normalisation,
    check_widths,
    images_to_tensor,
)
from services.policy.nets import ConvNet, init_output_bias
from services.policy.painting import PaintConfig, Painter
from services.policy.recurrent import build_seeded, export_module, restore_module
from services.policy.registry import register
from services.policy.train_config import TrainConfig
from services.policy.training import fit_frames, mse


@dataclass(frozen=True)
class ConvConfig:
    image: PaintConfig = field(default_factory=PaintConfig)
    filters: int = 10
    conv_layers: int = 3
    dense: tuple[int, ...] = (200, 100)

    def __post_init__(self) -> None:
        check_conv_stack(self.image, self.filters, self.conv_layers)
        check_widths("dense", self.dense)


@register("conv")
class ConvPolicy(LearnedPolicy):
    Config = ConvConfig
    config: ConvConfig

    def __init__(self, config: ConvConfig | None = None) -> None:
        super().__init__(config)
        self.painter = Painter(self.config.image)
        self.net = build_seeded(self._build, 0)
        self.net.eval()

    def _build(self) -> ConvNet:
        c = self.config
        return ConvNet(c.image.size, c.filters, c.conv_layers, c.dense)

    def reset(self) -> None:
        pass

    @torch.inference_mode()
    def act(self, tracks: Tracks) -> tuple[float, float]:
        out = self.net(images_to_tensor(self.painter.paint(tracks)[None]), one=True)
        v, omega = out[0].tolist()
        return clip_command(v, omega)

    @torch.inference_mode()
    def predict_encoded(self, frames: np.ndarray, chunk: int = 1024) -> np.ndarray:
        out = [
            self.net(images_to_tensor(frames[b : b + chunk])).numpy()
            for b in range(0, len(frames), chunk)
        ]
        return clip_commands(np.concatenate(out) if out else np.zeros((0, 2)))

    def predict(self, messages: Sequence[Tracks]) -> np.ndarray:
        return self.predict_encoded(self.painter.paint_all(messages))

    def fit(
        self, train: Sequence[Any], val: Sequence[Any], settings: TrainConfig, log: Log
    ) -> dict[str, Any]:
        if not settings.warm_start:
            self.net = build_seeded(self._build, settings.seed)
        # Memoryless: a split by windows keeps just the part's frames.
        inputs = [self.painter.paint_all(e.tracks)[e.samples] for e in train]
        targets = [e.labelled for e in train]
        if not settings.warm_start:
            init_output_bias(self.net.out, np.concatenate(targets).mean(0).tolist())
        val_x = [self.painter.paint_all(e.tracks)[e.samples] for e in val]
        val_y = np.concatenate([e.labelled for e in val]) if val else np.zeros((0, 2))

        def validate() -> float:
            if not val_x:
                return float("nan")
            return mse(np.concatenate([self.predict_encoded(x) for x in val_x]), val_y)

        info = fit_frames(
            self.net, inputs, targets, images_to_tensor, validate, settings, log, self.name
        )
        self.net.eval()
        return info

    def export(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return export_module(self.net), {"image_scale": IMAGE_SCALE}

    def restore(self, arrays: dict[str, np.ndarray], normalisation: dict[str, Any]) -> None:
        check_image_normalisation(normalisation)
        restore_module(self.net, arrays)
        self.net.eval()
