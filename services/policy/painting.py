"""DBSoC's input: the tracks of one instant painted onto a ternary image (§III-B, Fig. 3).

Each pixel is 0 (nobody), 1 (a person) or 2 (the primary interaction target).
A person is a filled disc; their velocity is a line from the centre in the
direction of motion, as long as the distance walked in `velocity_scale`
seconds, painted with the person's value. The target is painted last, so where
it overlaps someone it stays 2.

The image is the robot frame seen from above: the robot at the centre by
default, forward (x) up, left (y) to the left. OpenCV draws it, with sub-pixel
coordinates (cv2 `shift`), so a person moving a few centimetres changes the
rasterised disc and the networks are not blind below a pixel. About 15 µs a
message with five people.

Defaults and why:

    field            default  why
    size             64 px    0.125 m a pixel over 8 m: a body (0.2 m radius) is a disc
                              ~3 px across, 1.3 m of social distance ~10 px; three 2×
                              max-pools leave 8 × 8 × 10 = 640 features for the LSTM
    x_min, x_max     −4, 4 m  group members stand all round the robot (median target
                              bearing ~66°, 5 % beyond 160° in our group data), so behind
                              counts too; 4 m holds the social space and a follow pair
                              that pulls ahead (99 % of targets are within 4.1 m)
    y_min, y_max     −4, 4 m  left and right are alike; with the x extent, 85–89 % of all
                              tracked people (bystanders included) fall inside
    person_radius    0.2 m    a person's body; one pixel at least, whatever the resolution
    velocity_scale   1.0 s    a line as long as one second of walking: 1.2 m (~10 px) for
                              a brisk walker, under a pixel for someone swaying in a chat
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from schemas.messages import Tracks
from telesocial.config import ConfigError

EMPTY, PERSON, TARGET = 0, 1, 2
#: cv2's fixed-point sub-pixel bits: coordinates are given in 1/16 px.
_SHIFT = 4
_ONE = 1 << _SHIFT


@dataclass(frozen=True)
class PaintConfig:
    """The image: extent in the robot frame (m), size in pixels, how people look."""

    size: int = 64
    x_min: float = -4.0
    x_max: float = 4.0
    y_min: float = -4.0
    y_max: float = 4.0
    person_radius: float = 0.2
    velocity_scale: float = 1.0

    def __post_init__(self) -> None:
        if not 8 <= self.size <= 512:
            raise ConfigError("size", f"must be in [8, 512] px, got {self.size!r}")
        if not self.x_min < self.x_max:
            raise ConfigError("x_max", f"must be > x_min ({self.x_min}), got {self.x_max!r}")
        if not self.y_min < self.y_max:
            raise ConfigError("y_max", f"must be > y_min ({self.y_min}), got {self.y_max!r}")
        if not self.person_radius > 0:
            raise ConfigError("person_radius", f"must be > 0, got {self.person_radius!r}")
        if not self.velocity_scale >= 0:
            raise ConfigError("velocity_scale", f"must be >= 0, got {self.velocity_scale!r}")

    @property
    def row_res(self) -> float:
        """Metres of x per pixel row."""
        return (self.x_max - self.x_min) / self.size

    @property
    def col_res(self) -> float:
        """Metres of y per pixel column."""
        return (self.y_max - self.y_min) / self.size


class Painter:
    """Paints Tracks onto (size, size) uint8 ternary images with one PaintConfig."""

    def __init__(self, config: PaintConfig | None = None) -> None:
        self.config = c = config or PaintConfig()
        # Pixel centres are at integer cv2 coordinates: the -0.5 puts the extent's
        # edge on a pixel's edge.
        self._row_k = _ONE / c.row_res
        self._col_k = _ONE / c.col_res
        self._row0 = (c.x_max / c.row_res - 0.5) * _ONE
        self._col0 = (c.y_max / c.col_res - 0.5) * _ONE
        self._radius = max(_ONE, round(c.person_radius / min(c.row_res, c.col_res) * _ONE))

    def _point(self, x: float, y: float) -> tuple[int, int]:
        # (col, row) in 1/16 px; clamped so that far-away people stay valid ints for cv2.
        col = self._col0 - y * self._col_k
        row = self._row0 - x * self._row_k
        lim = 1 << 20
        return (round(min(max(col, -lim), lim)), round(min(max(row, -lim), lim)))

    def paint(self, tracks: Tracks, out: np.ndarray | None = None) -> np.ndarray:
        """One message as a (size, size) uint8 image; into `out` if given."""
        size = self.config.size
        if out is None:
            img = np.zeros((size, size), dtype=np.uint8)
        else:
            img = out
            img.fill(EMPTY)
        scale = self.config.velocity_scale
        # Others first, the target last: where they overlap, the target stays 2.
        for t in sorted(tracks.tracks, key=lambda t: t.is_target):
            value = TARGET if t.is_target else PERSON
            centre = self._point(t.x, t.y)
            if scale > 0:
                tip = self._point(t.x + t.vx * scale, t.y + t.vy * scale)
                cv2.line(img, centre, tip, value, 1, cv2.LINE_8, _SHIFT)
            cv2.circle(img, centre, self._radius, value, -1, cv2.LINE_8, _SHIFT)
        return img

    def paint_all(self, messages: Sequence[Tracks]) -> np.ndarray:
        """(T, size, size) uint8: every message of a sequence."""
        size = self.config.size
        out = np.zeros((len(messages), size, size), dtype=np.uint8)
        for i, m in enumerate(messages):
            self.paint(m, out[i])
        return out
