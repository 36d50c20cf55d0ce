"""What DBSoC and the LSTM baseline share: a per-step encoder, LSTMs, state carried.

At run time `act` encodes one message and advances the LSTM state by one step
(`RecurrentHead.step`); `reset` zeroes the state. Offline, `predict` runs the
whole sequence through `nn.LSTM` from a zero state: the same function, batched
(tests hold the two to 1e-5). `predict_windowed` is the paper's reading of "20
steps of history": each output from the last `history` inputs only, from a
zero state; it is what a model trained the windowed way is judged by
(bench/train_throughput.py).
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from schemas.messages import Tracks
from services.policy.artifact import ArtifactError
from services.policy.base import LearnedPolicy, Log, clip_command, clip_commands
from services.policy.nets import LSTMState, RecurrentHead, init_output_bias
from services.policy.train_config import TrainConfig
from services.policy.training import fit_sequences, mse


def build_seeded(build: Any, seed: int) -> nn.Module:
    """`build()` with torch's global RNG seeded, and left as it was afterwards."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def restore_module(module: nn.Module, arrays: dict[str, np.ndarray], prefix: str = "") -> None:
    """Load `arrays` (named like `module.state_dict()`, with `prefix`) strictly:
    ArtifactError naming the first tensor that is missing, extra or of the wrong shape."""
    own = module.state_dict()
    given = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
    missing = sorted(set(own) - set(given))
    extra = sorted(set(given) - set(own))
    if missing or extra:
        raise ArtifactError(f"weights do not match the config: missing {missing}, extra {extra}")
    for key, tensor in own.items():
        if tuple(given[key].shape) != tuple(tensor.shape):
            raise ArtifactError(
                f"weights do not match the config: {key} is {list(given[key].shape)}, "
                f"the config makes it {list(tensor.shape)}"
            )
    module.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in given.items()})


def export_module(module: nn.Module, prefix: str = "") -> dict[str, np.ndarray]:
    return {f"{prefix}{k}": v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


class RecurrentPolicy(LearnedPolicy):
    """A LearnedPolicy over `self.net` with a `.head: RecurrentHead`."""

    net: nn.Module

    def __init__(self, config: Any = None) -> None:
        super().__init__(config)
        self.net = build_seeded(self.build, 0)
        self.net.eval()
        self._state: LSTMState | None = None

    # --- what a subclass provides
    @abstractmethod
    def build(self) -> nn.Module:
        """A fresh, untrained net for this config."""

    @abstractmethod
    def encode(self, messages: Sequence[Tracks]) -> np.ndarray:
        """(T, ...) numpy inputs of a sequence (images, normalised features)."""

    @abstractmethod
    def to_tensor(self, batch: np.ndarray) -> torch.Tensor:
        """(B, T, ...) numpy → the net's input."""

    @abstractmethod
    def frame_features(self, x: torch.Tensor) -> torch.Tensor:
        """(N, ...) per-step inputs (one step each) → (N, F) LSTM inputs."""

    def step_features(self, x: torch.Tensor) -> torch.Tensor:
        """`frame_features` for the one step of `act`; override where a faster path
        for a single step exists (it must compute the same function)."""
        return self.frame_features(x)

    def fit_inputs(self, train: Sequence[Any]) -> None:
        """Learn input statistics from the training episodes (before encoding)."""

    @property
    def head(self) -> RecurrentHead:
        return self.net.head  # type: ignore[return-value]

    @property
    def history(self) -> int:
        return int(self.config.history)

    # --- serving
    def reset(self) -> None:
        self._state = None

    @torch.inference_mode()
    def act(self, tracks: Tracks) -> tuple[float, float]:
        x = self.to_tensor(self.encode([tracks])[None])[0]  # (1, ...) one step
        if self._state is None:
            self._state = self.head.zero_state(1)
        out, self._state = self.head.step(self.step_features(x), self._state)
        v, omega = out[0].tolist()
        return clip_command(v, omega)

    # --- offline
    @torch.inference_mode()
    def predict_encoded(self, x: np.ndarray) -> np.ndarray:
        """(T, 2) from an encoded sequence, from a zero state: `predict` without encoding."""
        if len(x) == 0:
            return np.zeros((0, 2))
        out, _ = self.net(self.to_tensor(x[None]))
        return clip_commands(out[0].numpy())

    def predict(self, messages: Sequence[Tracks]) -> np.ndarray:
        return self.predict_encoded(self.encode(messages))

    @torch.inference_mode()
    def predict_windowed_encoded(self, x: np.ndarray, chunk: int = 512) -> np.ndarray:
        """(T, 2): output t from inputs max(0, t - history + 1) … t only, from zero."""
        h = self.history
        n = len(x)
        if n == 0:
            return np.zeros((0, 2))
        step_in = self.to_tensor(x[None])[0]  # (T, ...)
        feats = self.frame_features(step_in)  # (T, F): per-step, no state
        out = np.zeros((n, 2), dtype=np.float32)
        first, _ = self.head(feats[None, : min(h - 1, n)])  # t < h - 1: the window is the prefix
        out[: min(h - 1, n)] = first[0].numpy()
        if n >= h:
            windows = feats.unfold(0, h, 1).permute(0, 2, 1)  # (T - h + 1, h, F)
            for b in range(0, len(windows), chunk):
                y, _ = self.head(windows[b : b + chunk])
                out[h - 1 + b : h - 1 + b + len(y)] = y[:, -1].numpy()
        return clip_commands(out)

    # --- training
    def fit(
        self,
        train: Sequence[Any],
        val: Sequence[Any],
        settings: TrainConfig,
        log: Log,
    ) -> dict[str, Any]:
        if not settings.warm_start:
            self.net = build_seeded(self.build, settings.seed)
            self.fit_inputs(train)
        inputs = [self.encode(e.tracks) for e in train]
        targets = [e.actions for e in train]
        if not settings.warm_start:
            labelled = np.concatenate([e.labelled for e in train])
            init_output_bias(self.head.out, labelled.mean(0).tolist())
        val_x = [self.encode(e.tracks) for e in val]
        val_m = [e.samples for e in val]
        val_y = np.concatenate([e.labelled for e in val]) if val else np.zeros((0, 2))
        predict = (
            self.predict_windowed_encoded if settings.mode == "windowed" else self.predict_encoded
        )

        def validate() -> float:
            if not val_x:
                return float("nan")
            outs = [predict(x)[m] for x, m in zip(val_x, val_m, strict=True)]
            return mse(np.concatenate(outs), val_y)

        def forward(x: torch.Tensor) -> torch.Tensor:
            return self.net(x)[0]

        info = fit_sequences(
            self.net,
            forward,
            inputs,
            targets,
            self.to_tensor,
            validate,
            self.history,
            settings,
            log,
            self.name,
            samples=None if all(e.mask is None for e in train) else [e.samples for e in train],
        )
        self.net.eval()
        self.reset()
        info["mode"] = settings.mode
        return info
