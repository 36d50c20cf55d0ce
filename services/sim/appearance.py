"""What the simulated RGB-D person detector reports of a person's looks: a noisy descriptor.

Real RGB-D people detectors (and the re-identification networks beside them)
give each detection an appearance vector, from the colours of the clothes and
the body's shape. The simulated one does too, with the troubles a lab has:

- **clothes**: each person's true descriptor is a random unit vector of `dims`
  numbers, drawn when the episode starts (and for anyone who turns up later).
  With `similar_prob` a person dresses like someone already in the room
  (their vector plus `similar_sigma` per number): two people in the same
  uniform, whom appearance alone cannot tell apart;
- **lighting**: `lights` light zones per episode (windows, lamps) at random
  places in the room, each casting a colour (a random vector of norm
  `lighting` at its centre, fading as a Gaussian of `light_radius`). A person
  walking from one zone to another changes colour as a camera sees them;
- **noise**: `sigma` per number up close, growing with depth (a farther
  person is fewer pixels: ×(1 + `depth_gain` · d / 4.5 m)), plus
  `occlusion_sigma` times the part of the person hidden behind nearer people
  (the image crop then holds some of the person in front);
- the observed vector is normalised to unit length (as re-id embeddings are)
  and rounded to 3 decimals (on the wire, JSON).

False positives get a random unit vector each time (nothing real is there).

    parameter        default   why
    dims             8         a coarse colour descriptor (upper/lower body × 4 hues)
    sigma            0.06      per number up close: same person, two frames, cosine
                               distance ~0.03
    depth_gain       1.0       doubles the noise at the camera's 4.5 m range
    occlusion_sigma  0.3       a person half hidden: +0.15 per number
    lighting         0.35      a zone shifts a colour by about a third of its norm
    lights           3         per episode
    light_radius     2.0 m     a zone's reach (Gaussian σ)
    similar_prob     0.25      a quarter of the people look like someone else there
    similar_sigma    0.08      ...to cosine distance ~0.03: the same as noise

Its random numbers come from a stream of their own (services/sim/sensors.py's
SensorSuite), so turning descriptors on or off changes no other reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.sim.state import WorldState
from telesocial.config import ConfigError

#: The camera's default working range: the depth at which noise has grown by `depth_gain`.
_REFERENCE_DEPTH = 4.5


@dataclass(frozen=True)
class AppearanceConfig:
    enabled: bool = True
    dims: int = 8
    sigma: float = 0.06
    depth_gain: float = 1.0
    occlusion_sigma: float = 0.3
    lighting: float = 0.35
    lights: int = 3
    light_radius: float = 2.0
    similar_prob: float = 0.25
    similar_sigma: float = 0.08

    def __post_init__(self) -> None:
        if (
            not isinstance(self.dims, int)
            or isinstance(self.dims, bool)
            or not 2 <= self.dims <= 64
        ):
            raise ConfigError("dims", f"must be an integer in [2, 64], got {self.dims!r}")
        if not isinstance(self.lights, int) or isinstance(self.lights, bool) or self.lights < 0:
            raise ConfigError("lights", f"must be an integer >= 0, got {self.lights!r}")
        for name in ("sigma", "depth_gain", "occlusion_sigma", "lighting", "similar_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(name, f"must be a finite number >= 0, got {value!r}")
        if not (math.isfinite(self.light_radius) and self.light_radius > 0):
            raise ConfigError("light_radius", f"must be > 0, got {self.light_radius!r}")
        if not (math.isfinite(self.similar_prob) and 0 <= self.similar_prob <= 1):
            raise ConfigError("similar_prob", f"must be in [0, 1], got {self.similar_prob!r}")


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else np.eye(len(v))[0]


class AppearanceModel:
    """The people's clothes and the room's lights of one episode, and what a camera sees."""

    def __init__(self, config: AppearanceConfig | None = None, seed: object = 0) -> None:
        self.config = config or AppearanceConfig()
        self.rng = np.random.default_rng(seed)  # type: ignore[arg-type]
        self.clothes: dict[int, np.ndarray] = {}
        self._lights = np.zeros((0, 2))
        self._casts = np.zeros((0, self.config.dims))

    def reseed(self, seed: object) -> None:
        """Start the stream again: clothes not drawn yet by `reset` are drawn anew."""
        self.rng = np.random.default_rng(seed)  # type: ignore[arg-type]
        self.clothes = {}

    def reset(self, state: WorldState) -> None:
        """A new episode: new lights, and clothes for everyone in the room, in id order."""
        cfg, rng = self.config, self.rng
        self.clothes = {}
        self._lights = rng.random((cfg.lights, 2)) * (state.width, state.depth)
        casts = rng.standard_normal((cfg.lights, cfg.dims))
        norms = np.maximum(np.linalg.norm(casts, axis=1, keepdims=True), 1e-12)
        self._casts = casts / norms * cfg.lighting
        for person in sorted(state.people, key=lambda p: p.id):
            self._dress(person.id)

    def _dress(self, pid: int) -> np.ndarray:
        cfg, rng = self.config, self.rng
        if self.clothes and rng.random() < cfg.similar_prob:
            like = list(self.clothes.values())[int(rng.integers(len(self.clothes)))]
            vector = _unit(like + cfg.similar_sigma * rng.standard_normal(cfg.dims))
        else:
            vector = _unit(rng.standard_normal(cfg.dims))
        self.clothes[pid] = vector
        return vector

    def observe(self, pid: int, x: float, y: float, depth: float, covered: float) -> list[float]:
        """Person `pid` at world point (x, y), seen at `depth` m with `covered` of them hidden."""
        cfg = self.config
        true = self.clothes.get(pid)
        if true is None:  # someone who walked in after the episode began
            true = self._dress(pid)
        seen = true.copy()
        if len(self._lights):
            d2 = ((self._lights - (x, y)) ** 2).sum(axis=1)
            seen += np.exp(-d2 / (2 * cfg.light_radius**2)) @ self._casts
        sigma = cfg.sigma * (1 + cfg.depth_gain * depth / _REFERENCE_DEPTH)
        sigma += cfg.occlusion_sigma * covered
        seen += sigma * self.rng.standard_normal(cfg.dims)
        return np.round(_unit(seen), 3).tolist()

    def spurious(self) -> list[float]:
        """A false positive's descriptor: nothing real is there."""
        return np.round(_unit(self.rng.standard_normal(self.config.dims)), 3).tolist()
