"""What makes the expert look like a person on a joystick: delay, a wandering hand, ramps.

The controller decides what it wants from the state it sees now; `JoystickHand` turns
that intent into the command the base receives a reaction delay later, with low-pass
noise on it, ramped within the base's acceleration limits and clipped to its speeds.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from services.sim.expert.config import PilotConfig
from telesocial.robot import ramp, slew

#: Normal draws taken from the generator at a time.
NORMAL_BLOCK = 256


class JoystickHand:
    """The pilot's hand: a delay line, Ornstein-Uhlenbeck noise and the base's limits."""

    def __init__(self, cfg: PilotConfig) -> None:
        self.cfg = cfg
        self.delay = 0.0
        self._queue: deque[tuple[float, float]] = deque([(0.0, 0.0)] * 2, maxlen=2)
        self._frac = 0.0
        self._noise = (0.0, 0.0)
        self._last = (0.0, 0.0)
        self._rng = np.random.default_rng(0)
        self._normals: list[float] = []
        #: The command of the last `apply` had the hand not wobbled this step (same delay,
        #: same ramp state): what the step's noise added is the difference (the error
        #: floor, evaluation/error_floor.py).
        self.clean = (0.0, 0.0)

    def reset(self, rng: np.random.Generator) -> None:
        """A new episode: a fresh delay drawn for it, the stick centred."""
        cfg = self.cfg
        self._rng = rng
        self._normals: list[float] = []
        self.delay = float(rng.uniform(cfg.reaction_delay_min, cfg.reaction_delay_max))
        steps = self.delay / cfg.dt
        whole = math.floor(steps)
        # Intents aged whole+1 and whole steps: the delayed command lies between them.
        # The stick starts centred: the first `delay` seconds the pilot is still reacting.
        self._queue = deque([(0.0, 0.0)] * (whole + 2), maxlen=whole + 2)
        self._frac = steps - whole
        self._noise = (0.0, 0.0)
        self._last = (0.0, 0.0)
        self.clean = (0.0, 0.0)

    def apply(self, v: float, omega: float) -> tuple[float, float]:
        """The command the base gets this step, given what the pilot wants now."""
        self._queue.append((v, omega))
        (v_old, w_old), (v_new, w_new) = self._queue[0], self._queue[1]
        f = self._frac
        v_late = v_new + f * (v_old - v_new)
        w_late = w_new + f * (w_old - w_new)
        self.clean = self._limit(v_late, w_late)
        v_late, w_late = self._add_noise(v_late, w_late)
        return self._ramp(v_late, w_late)

    def _add_noise(self, v: float, omega: float) -> tuple[float, float]:
        cfg = self.cfg
        a = math.exp(-cfg.dt / cfg.noise_tau)
        b = math.sqrt(1.0 - a * a)
        e_v, e_w = self._normal(), self._normal()
        n_v = a * self._noise[0] + b * cfg.noise_v * e_v
        n_w = a * self._noise[1] + b * cfg.noise_omega * e_w
        self._noise = (n_v, n_w)
        # Noise scales with how far the stick is pushed: a hand off a centred stick is
        # still, so the robot rests when the pilot means it to.
        deflection = min(1.0, abs(v) / (0.25 * cfg.v_max) + abs(omega) / (0.25 * cfg.omega_max))
        return v + deflection * n_v, omega + deflection * n_w

    def _normal(self) -> float:
        """One standard normal draw, from a block drawn ahead (a draw per call is slow)."""
        if not self._normals:
            self._normals = self._rng.standard_normal(NORMAL_BLOCK).tolist()
        return self._normals.pop()

    def _ramp(self, v: float, omega: float) -> tuple[float, float]:
        self._last = self._limit(v, omega)
        return self._last

    def _limit(self, v: float, omega: float) -> tuple[float, float]:
        """(v, ω) clipped to the base's speeds and ramped from the last command."""
        cfg = self.cfg
        v = min(max(v, cfg.v_min), cfg.v_max)
        omega = min(max(omega, -cfg.omega_max), cfg.omega_max)
        last_v, last_w = self._last
        # The base's own rule (telesocial/robot.py): gentle speeding up, harder braking,
        # and through zero a stop first, so that every label is a command the base can
        # follow exactly.
        return (
            ramp(last_v, v, cfg.accel, cfg.decel, cfg.dt),
            slew(last_w, omega, cfg.angular_accel, cfg.dt),
        )
