"""The settings of a training run, with no torch in them.

The policies' `fit` signatures, the `telesocial train` flags and Table I all
name these settings; only the loops that use them (training.py) need torch.

    field           default  why
    seed            0        initial weights, batch order, split
    epochs          30       a cap: early stopping ends sooner
    patience        5        epochs without a better validation MSE before stopping
    lr              1e-3     Adam's default
    batch_size      4        sequences per update: 4 × 40 = 160 loss steps, ~120 updates
                             an epoch on the paper-size group data (with 8 × 60 the LSTMs
                             sat on their first plateau until early stopping ended them)
    seq_len         40       loss steps per sequence; with 20 steps of burn-in that is
                             1.5 frames computed per sample (20 windowed)
    window_batch    32       windows per update in windowed mode
    frame_batch     128      frames per update for the memoryless CONV
    grad_clip       1.0      gradient norm cap: LSTMs spike now and then early on
    max_minutes     0        wall-time cap (0: none); the best epoch so far is kept
    threads         1        torch threads: the machine is shared, and 2 threads ran
                             slower than 1 here
    test_fraction   0.2      the paper's 20 % of the data, as whole episodes
    val_fraction    0.1      of the rest, for early stopping only
    split           episodes whole episodes held out (ours); "windows": samples drawn at
                             random, the paper's "20 % of the data" (dataset.split_windows)
    mode            tbptt    sequences with burn-in; "windowed" is the paper's one
                             window per sample (bench/train_throughput.py)
    weight_decay    0        decoupled weight decay (AdamW); 0 is plain Adam
    lr_schedule     constant "cosine": annealed to 0 over `epochs`; "plateau": halved after
                             2 epochs without a better validation MSE
    standardise_outputs false  the loss on v and ω each divided by its training std (ω
                             varies ~10x more than v, so plain MSE is mostly ω); the
                             reported MSE is always in m/s and rad/s
    warm_start      false    go on from the policy's current weights and input
                             normalisation instead of fresh ones (the correction loop's
                             rounds); GBR, whose trees are not refined, fits anew
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from telesocial.config import ConfigError

#: Where progress lines go (stderr for `telesocial train`, nowhere in tests).
Log = Callable[[str], None]

Mode = Literal["tbptt", "windowed"]
Split = Literal["episodes", "windows"]
#: The split units, for flags and checks (dataset.make_split builds them).
SPLIT_UNITS: tuple[str, ...] = ("episodes", "windows")
Schedule = Literal["constant", "cosine", "plateau"]


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    epochs: int = 30
    patience: int = 5
    lr: float = 1e-3
    batch_size: int = 4
    seq_len: int = 40
    window_batch: int = 32
    frame_batch: int = 128
    grad_clip: float = 1.0
    max_minutes: float = 0.0
    threads: int = 1
    test_fraction: float = 0.2
    val_fraction: float = 0.1
    mode: Mode = "tbptt"
    warm_start: bool = False
    split: Split = "episodes"
    weight_decay: float = 0.0
    lr_schedule: Schedule = "constant"
    standardise_outputs: bool = False

    def __post_init__(self) -> None:
        positive = ("epochs", "batch_size", "seq_len", "window_batch", "frame_batch", "threads")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(name, f"must be an integer >= 1, got {value!r}")
        if not isinstance(self.patience, int) or self.patience < 1:
            raise ConfigError("patience", f"must be an integer >= 1, got {self.patience!r}")
        if not self.lr > 0:
            raise ConfigError("lr", f"must be > 0, got {self.lr!r}")
        if not self.grad_clip > 0:
            raise ConfigError("grad_clip", f"must be > 0, got {self.grad_clip!r}")
        if not self.max_minutes >= 0:
            raise ConfigError("max_minutes", f"must be >= 0, got {self.max_minutes!r}")
        if not 0 < self.test_fraction < 1:
            raise ConfigError("test_fraction", f"must be in (0, 1), got {self.test_fraction!r}")
        if not 0 <= self.val_fraction < 1:
            raise ConfigError("val_fraction", f"must be in [0, 1), got {self.val_fraction!r}")
        if self.mode not in ("tbptt", "windowed"):
            raise ConfigError("mode", f"must be 'tbptt' or 'windowed', got {self.mode!r}")
        if not self.weight_decay >= 0:
            raise ConfigError("weight_decay", f"must be >= 0, got {self.weight_decay!r}")
        if self.lr_schedule not in ("constant", "cosine", "plateau"):
            raise ConfigError(
                "lr_schedule", f"must be constant, cosine or plateau, got {self.lr_schedule!r}"
            )
        if self.split not in SPLIT_UNITS:
            raise ConfigError("split", f"must be 'episodes' or 'windows', got {self.split!r}")
