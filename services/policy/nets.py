"""The networks of DBSoC and its neural baselines (§III-D, Fig. 4; §IV).

- `ConvStack`: three conv layers of 10 3×3 filters (padding 1), each followed
  by max-pool 2 and ReLU. Max-pool and ReLU commute (both monotone), so pooling
  first is the paper's conv → ReLU → pool exactly, on a quarter of the values:
  on a CPU these element-wise passes cost more than the convolutions.
- `RecurrentHead`: LSTM 200 → LSTM 100 → dense → (v, ω). `forward` runs whole
  sequences (training, offline evaluation); `step` runs one tick with
  `torch.lstm_cell` on the same parameters (serving), far cheaper per call than
  `nn.LSTM` on a length-1 sequence, and equal to it to float rounding.
- `DBSoCNet` = ConvStack + RecurrentHead; `LSTMNet` = RecurrentHead on feature
  vectors; `ConvNet` = ConvStack + dense 200 → dense 100 (ReLU) → (v, ω): the
  same widths as the LSTMs, without memory.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from services.policy.sparse_conv import SparseFront

#: Per-layer LSTM state: (h, c), each (batch, hidden).
LSTMState = list[tuple[torch.Tensor, torch.Tensor]]


class ConvStack(nn.Module):
    """(N, 1, S, S) images → (N, filters · (S / 2^layers)²) features."""

    def __init__(self, size: int, filters: int = 10, layers: int = 3) -> None:
        super().__init__()
        if size >> layers < 1:
            raise ValueError(f"a {size} px image does not survive {layers} 2× poolings")
        channels = [1] + [filters] * layers
        self.convs = nn.ModuleList(
            nn.Conv2d(a, b, kernel_size=3, padding=1) for a, b in itertools.pairwise(channels)
        )
        self.out_features = filters * (size >> layers) ** 2
        # NHWC: oneDNN's convolutions (and their backward) run about twice as fast on a
        # CPU; the weights keep this layout through load_state_dict (copy_ in place).
        self.to(memory_format=torch.channels_last)
        self._one_key: tuple[tuple[int, int], ...] = ()
        self._one: list[tuple[torch.Tensor, torch.Tensor | None]] = []
        self._many_key: tuple[tuple[int, int], ...] = ()
        self._many: list[tuple[torch.Tensor, torch.Tensor | None]] = []
        self._sparse_key: tuple[tuple[int, int], ...] = ()
        self._sparse: SparseFront | None = None
        # The sparse front (sparse_conv.py) needs two layers that pool evenly.
        self._sparse_ok = channels[0] == 1 and layers >= 2 and size % 4 == 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for conv in self.convs:
            x = F.relu(F.max_pool2d(conv(x), 2))  # = pool(relu(conv(x)))
        return x.flatten(1)  # (N, F)

    def _weights_key(self) -> tuple[tuple[int, int], ...]:
        # Which weights a cached copy was made from: a load or a training step changes it.
        return tuple((p.data_ptr(), p._version) for p in self.parameters())

    def forward_one(self, x: torch.Tensor) -> torch.Tensor:
        """`forward` for serving (no autograd): one frame, or a closed-loop batch of
        episodes' frames; the same function as `forward`, to float rounding.

        One frame: NCHW copies of the weights and `max_pool2`, twice as fast as
        the batch path. Several: the first two layers from the image's non-empty
        cells (`_forward_sparse`), else oneDNN's blocked layout (`_forward_many`)."""
        if x.shape[0] > 1 and self._sparse_ok:
            return self._forward_sparse(x)
        if x.shape[0] > 1 and torch.backends.mkldnn.is_available():
            return self._forward_many(x)
        key = self._weights_key()
        if key != self._one_key:
            self._one = [
                (c.weight.detach().clone(memory_format=torch.contiguous_format), c.bias)
                for c in self.convs
            ]
            self._one_key = key
        x = x.contiguous()
        for weight, bias in self._one:
            x = F.relu(max_pool2(F.conv2d(x, weight, bias, padding=1)))
        return x.flatten(1)  # (N, F)

    def _forward_sparse(self, x: torch.Tensor) -> torch.Tensor:
        """`forward` with layers 1-2 computed where the image is not empty (a ternary
        image is 0 on ~98 % of its pixels), the rest dense: at batch 8-16 about 1.6x
        the oneDNN path; at batch 1 no faster than the NCHW one."""
        key = self._weights_key()
        if key != self._sparse_key or self._sparse is None:
            self._sparse = SparseFront(self.convs[0], self.convs[1], x.shape[-1])
            self._sparse_key = key
        front = self._sparse(x.detach()[:, 0].float().numpy())  # (N, S/4, S/4, C)
        y = torch.from_numpy(front).permute(0, 3, 1, 2)  # NHWC memory: channels_last
        for conv in self.convs[2:]:
            y = F.relu(F.max_pool2d(conv(y), 2))
        return y.contiguous().flatten(1)  # (N, F), NCHW order as `forward`

    def _forward_many(self, x: torch.Tensor) -> torch.Tensor:
        """`forward` on oneDNN (mkldnn) tensors: the feature maps stay in its blocked
        layout from the first conv to the last pool, with no reorder between layers.
        At batch 8-16 about 1.5x the NCHW path, whose cost per frame grows once a
        batch's feature maps outgrow the cache."""
        key = self._weights_key()
        if key != self._many_key:
            self._many = [(c.weight.detach().to_mkldnn(), c.bias) for c in self.convs]
            self._many_key = key
        x = x.contiguous().to_mkldnn()
        for weight, bias in self._many:
            x = F.relu(F.max_pool2d(F.conv2d(x, weight, bias, padding=1), 2))
        return x.to_dense().flatten(1)  # (N, F)


def max_pool2(x: torch.Tensor) -> torch.Tensor:
    """2×2 max-pooling, stride 2 (odd edges dropped, as F.max_pool2d(x, 2) does), as the
    maximum of the four strided quarter images: the same values, several times faster
    than F.max_pool2d on one small NCHW frame (but slower in NHWC training batches)."""
    h, w = x.shape[-2] // 2 * 2, x.shape[-1] // 2 * 2
    x = x[..., :h, :w]
    top = torch.maximum(x[..., 0::2, 0::2], x[..., 0::2, 1::2])
    bottom = torch.maximum(x[..., 1::2, 0::2], x[..., 1::2, 1::2])
    return torch.maximum(top, bottom)


class RecurrentHead(nn.Module):
    """(B, T, F) → (B, T, 2) through stacked LSTMs and a dense layer."""

    def __init__(
        self, in_features: int, sizes: Sequence[int] = (200, 100), dropout: float = 0.0
    ) -> None:
        super().__init__()
        dims = [in_features, *sizes]
        self.lstms = nn.ModuleList(
            nn.LSTM(a, b, batch_first=True) for a, b in itertools.pairwise(dims)
        )
        self.out = nn.Linear(dims[-1], 2)
        #: On each LSTM's outputs while training only: serving (`step`) never drops.
        self.dropout = dropout

    def forward(
        self, x: torch.Tensor, state: LSTMState | None = None
    ) -> tuple[torch.Tensor, LSTMState]:
        new: LSTMState = []
        for i, lstm in enumerate(self.lstms):
            hc = None if state is None else tuple(s.unsqueeze(0) for s in state[i])
            x, (h, c) = lstm(x, hc)  # (B, T, H)
            new.append((h[0], c[0]))
            if self.dropout and self.training:
                x = F.dropout(x, self.dropout)
        return self.out(x), new

    def zero_state(self, batch: int = 1) -> LSTMState:
        return [
            (torch.zeros(batch, lstm.hidden_size), torch.zeros(batch, lstm.hidden_size))
            for lstm in self.lstms
        ]

    def step(self, x: torch.Tensor, state: LSTMState) -> tuple[torch.Tensor, LSTMState]:
        """One tick: (B, F) → (B, 2), with the state carried in and out."""
        new: LSTMState = []
        for lstm, hc in zip(self.lstms, state, strict=True):
            h, c = torch.lstm_cell(
                x, hc, lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0
            )
            new.append((h, c))
            x = h
        return self.out(x), new


class DBSoCNet(nn.Module):
    """Ternary image sequences (B, T, 1, S, S) → (v, ω) sequences (B, T, 2)."""

    def __init__(
        self,
        size: int,
        filters: int = 10,
        layers: int = 3,
        lstm: Sequence[int] = (200, 100),
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.encoder = ConvStack(size, filters, layers)
        self.head = RecurrentHead(self.encoder.out_features, lstm, dropout)

    def forward(
        self, frames: torch.Tensor, state: LSTMState | None = None
    ) -> tuple[torch.Tensor, LSTMState]:
        b, t = frames.shape[:2]
        z = self.encoder(frames.flatten(0, 1)).view(b, t, -1)  # (B, T, F)
        return self.head(z, state)


class LSTMNet(nn.Module):
    """Feature sequences (B, T, F) → (B, T, 2): the LSTM baseline, no convolution."""

    def __init__(
        self, in_features: int, lstm: Sequence[int] = (200, 100), dropout: float = 0.0
    ) -> None:
        super().__init__()
        self.head = RecurrentHead(in_features, lstm, dropout)

    def forward(
        self, x: torch.Tensor, state: LSTMState | None = None
    ) -> tuple[torch.Tensor, LSTMState]:
        return self.head(x, state)


class ConvNet(nn.Module):
    """Single images (N, 1, S, S) → (N, 2): the CONV baseline, no memory."""

    def __init__(
        self, size: int, filters: int = 10, layers: int = 3, dense: Sequence[int] = (200, 100)
    ) -> None:
        super().__init__()
        self.encoder = ConvStack(size, filters, layers)
        dims = [self.encoder.out_features, *dense]
        self.dense = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))
        self.out = nn.Linear(dims[-1], 2)

    def forward(self, frames: torch.Tensor, one: bool = False) -> torch.Tensor:
        """`one`: the encoder's single-frame path (serving), the same function."""
        x = self.encoder.forward_one(frames) if one else self.encoder(frames)
        for layer in self.dense:
            x = F.relu(layer(x))
        return self.out(x)


def init_output_bias(layer: nn.Linear, mean: Sequence[float]) -> None:
    """Start the output at the demonstrations' mean (v, ω): the first epochs then learn
    the variation, not the offset."""
    with torch.no_grad():
        layer.bias.copy_(torch.as_tensor(mean, dtype=layer.bias.dtype))


def state_arrays(module: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
