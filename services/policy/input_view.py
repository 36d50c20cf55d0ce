"""`policy/input`: the painted image the active policy acts on, for people to watch.

The console draws what DBSoC (or CONV) sees. Painting one message again costs
about 15 µs (painting.py), so the service repaints the tick's tracks with the
active policy's own painter rather than reaching into the policy, and does it
at most `rate` times a second: the image is for eyes, not for the control path,
and 5 Hz of 1 KiB messages costs the wire and the recorder next to nothing.
"""

from __future__ import annotations

import base64
import time
from collections.abc import Callable

import numpy as np

from schemas.messages import PolicyInput, Tracks
from services.policy.base import Policy
from services.policy.painting import Painter


def pack_ternary(image: np.ndarray) -> str:
    """A (S, S) image of values 0-2 as base64, four pixels a byte, the first in the
    lowest two bits (the layout PolicyInput documents)."""
    flat = np.asarray(image, dtype=np.uint8).reshape(-1) & 3
    pad = (-flat.size) % 4
    if pad:
        flat = np.concatenate([flat, np.zeros(pad, dtype=np.uint8)])
    quads = flat.reshape(-1, 4)
    packed = quads[:, 0] | quads[:, 1] << 2 | quads[:, 2] << 4 | quads[:, 3] << 6
    return base64.b64encode(packed.astype(np.uint8).tobytes()).decode("ascii")


def unpack_ternary(pixels: str, size: int) -> np.ndarray:
    """The inverse of `pack_ternary`: a (size, size) uint8 image."""
    raw = np.frombuffer(base64.b64decode(pixels), dtype=np.uint8)
    flat = np.stack([(raw >> shift) & 3 for shift in (0, 2, 4, 6)], axis=1).reshape(-1)
    if flat.size < size * size:
        raise ValueError(f"{raw.size} bytes hold fewer than {size}² pixels")
    return flat[: size * size].reshape(size, size)


class InputView:
    """Decides when to publish the active policy's input, and makes the message."""

    def __init__(self, rate: float = 5.0, clock: Callable[[], float] = time.monotonic) -> None:
        if not 0 < rate <= 50:
            raise ValueError(f"policy input rate must be in (0, 50] Hz, got {rate!r}")
        self.period = 1.0 / rate
        self._clock = clock
        self._next = 0.0

    def message(self, policy: Policy, tracks: Tracks) -> PolicyInput | None:
        """The input of `policy` on `tracks` if one is due and it paints, else None."""
        painter = getattr(policy, "painter", None)
        if not isinstance(painter, Painter):
            return None  # LSTM, GBR, hardcoded: no image to show
        now = self._clock()
        if now < self._next:
            return None
        # On a grid, so a late tick does not push every later one back.
        self._next = max(self._next + self.period, now)
        c = painter.config
        return PolicyInput(
            header=tracks.header,
            policy=policy.name,
            artifact=policy.artifact,
            size=c.size,
            x_min=c.x_min,
            x_max=c.x_max,
            y_min=c.y_min,
            y_max=c.y_max,
            pixels=pack_ternary(painter.paint(tracks)),
        )
