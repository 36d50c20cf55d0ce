"""The conv stack's first two layers for mostly-empty images, exactly as `ConvStack.forward`.

DBSoC's input is a ternary image that is 0 almost everywhere: a few people, each
a disc of ~3 px and a short line, so 1-2 % of the pixels. Away from them the
first layer's output is its bias and the second layer's a fixed map. This
computes what `ConvStack.forward` computes (to float rounding: the sums are the
same products added in another order) from the non-empty neighbourhoods only:

- layer 1: a pooled cell depends on a 4 × 4 input patch (its 2 × 2 conv outputs,
  each a 3 × 3 window). The four convolutions of a cell are one product of its
  patch with the kernel placed at the four offsets (a 16 × 4·filters matrix),
  then the max over the four (the pool), plus the bias, ReLU. A cell whose patch
  is all 0 is relu(bias): only the other cells are computed;
- layer 2: the same, on the difference from layer 1's constant background
  (convolution is linear): the conv of the background is a map computed once
  per weights, the cells near a non-empty one add their patch's product;
- the layers after that run dense (they are small).

Why: a 64 px image's first two convolutions are ~90 % of the stack's
multiply-adds, and at the batch sizes of a closed-loop run (8-16 episodes) the
dense kernels cost ~0.1 ms a frame; this is a fraction of that.
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.lib.stride_tricks import sliding_window_view
from torch.nn import functional as F

_PHASES = ((0, 0), (0, 1), (1, 0), (1, 1))  # the four conv outputs of a 2 × 2 pool cell


def _phase_matrix(weight: np.ndarray) -> np.ndarray:
    """(in · 16, 4 · out): a 4 × 4 patch (channel-major) times this = the conv outputs
    at the pool cell's four positions, phase-major."""
    out_ch, in_ch = weight.shape[:2]
    m = np.zeros((in_ch, 4, 4, 4, out_ch), np.float32)
    for p, (di, dj) in enumerate(_PHASES):
        m[:, di : di + 3, dj : dj + 3, p, :] = weight.transpose(1, 2, 3, 0)
    return m.reshape(in_ch * 16, 4 * out_ch)


def _cells(active: np.ndarray) -> np.ndarray:
    """(B, H/2, W/2): pool cells whose 4 × 4 input patch (stride 2, padding 1) holds an
    active pixel of the (B, H, W) mask."""
    b, h, w = active.shape
    padded = np.zeros((b, h + 2, w + 2), bool)
    padded[:, 1:-1, 1:-1] = active
    # Any of each 2 × 2 block (strided ORs: numpy's any over two axes is far slower),
    # then any of each 2 × 2 of blocks.
    blocks = padded[:, 0::2, 0::2] | padded[:, 1::2, 0::2] | padded[:, 0::2, 1::2]
    blocks |= padded[:, 1::2, 1::2]
    return blocks[:, :-1, :-1] | blocks[:, 1:, :-1] | blocks[:, :-1, 1:] | blocks[:, 1:, 1:]


def _patches(padded: np.ndarray, b: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(n, C · 16): the 4 × 4 patches (channel-major) of cells (b, i, j) of a padded
    (B, H+2, W+2, C) map."""
    windows = sliding_window_view(padded, (4, 4), axis=(1, 2))[:, ::2, ::2]  # (B, h, w, C, 4, 4)
    return windows[b, i, j].reshape(len(b), padded.shape[-1] * 16)  # -1 fails for n = 0


def _matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # torch's, not numpy's: numpy's OpenBLAS starts its own threads for products this
    # size, which on a loaded machine (or beside a second worker) stall each other; torch
    # keeps to the one thread per process that the runner sets.
    return torch.mm(torch.from_numpy(a), torch.from_numpy(b)).numpy()


def _arrays(conv: torch.nn.Conv2d) -> tuple[np.ndarray, np.ndarray]:
    if conv.bias is None or conv.kernel_size != (3, 3) or conv.padding != (1, 1):
        raise ValueError(f"the sparse front needs 3 x 3 convs with padding 1 and a bias: {conv}")
    weight = conv.weight.detach().float().contiguous().numpy()
    return weight, conv.bias.detach().float().numpy()


class SparseFront:
    """Layers 1-2 of a ConvStack (3 × 3 convs, padding 1, max-pool 2, ReLU each) from
    the non-empty cells of (B, S, S) images, S a multiple of 4; `__call__` gives layer
    2's output, NHWC. Built for one set of weights and one image size."""

    def __init__(self, conv0: torch.nn.Conv2d, conv1: torch.nn.Conv2d, size: int) -> None:
        with torch.no_grad():
            w0, b0 = _arrays(conv0)
            w1, b1 = _arrays(conv1)
            self.m0, self.b0 = _phase_matrix(w0), b0
            self.bg0 = np.maximum(b0, 0.0)  # layer 1 where the input patch is all 0
            self.m1 = _phase_matrix(w1)
            half = size // 2
            background = np.broadcast_to(self.bg0[:, None, None], (1, len(b0), half, half))
            a1 = F.conv2d(
                torch.from_numpy(background.copy()),
                conv1.weight.float().contiguous(),
                conv1.bias.float(),
                padding=1,
            )[0].numpy()
        # Layer 2's conv of the background at each cell's four positions: (S/4, S/4, 4, out).
        phases = np.stack([a1[:, di::2, dj::2] for di, dj in _PHASES])
        self.a1 = phases.transpose(2, 3, 0, 1).copy()
        self.bg1 = np.maximum(self.a1.max(axis=2), 0.0)  # (S/4, S/4, out)
        self.out0, self.out1 = len(b0), len(b1)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(B, S, S) float32 images → (B, S/4, S/4, out) float32 (NHWC)."""
        n, size = x.shape[0], x.shape[-1]
        half, quarter = size // 2, size // 4
        xp = np.zeros((n, size + 2, size + 2, 1), np.float32)
        xp[:, 1:-1, 1:-1, 0] = x
        live0 = _cells(x != 0)  # (B, S/2, S/2)
        b, i, j = np.nonzero(live0)
        v0 = _matmul(_patches(xp, b, i, j), self.m0).reshape(len(b), 4, self.out0).max(axis=1)
        # Layer 2 runs on the difference from layer 1's background: 0 off the live cells.
        d0 = np.zeros((n, half + 2, half + 2, self.out0), np.float32)
        d0[b, i + 1, j + 1] = np.maximum(v0 + self.b0, 0.0) - self.bg0
        b, i, j = np.nonzero(_cells(live0))
        v1 = _matmul(_patches(d0, b, i, j), self.m1).reshape(len(b), 4, self.out1)
        v1 += self.a1[i, j]
        out = np.empty((n, quarter, quarter, self.out1), np.float32)
        out[:] = self.bg1
        out[b, i, j] = np.maximum(v1.max(axis=1), 0.0)
        return out
