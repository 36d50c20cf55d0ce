"""SafetyLimiter: mux, limits, proximity, watchdog and e-stop, with no Zenoh in it.

Inputs arrive through `on_pilot`, `on_policy`, `on_tracks`, `on_laser` with the
time they were received (`now`, on the limiter's clock: the stack's timing
clock live, sim seconds with a simulator and monotonic seconds without one;
sim seconds in lockstep). Header stamps are not used for freshness: they may
be another host's, and a clock skew must not make a stale command look fresh.
`tick(now, stamp)` produces the one command the base executes, stamped with
the stack's time; `halt` (e.g. "clock_stale": the simulator stopped, so the
limiter's own clock did too) stops at once, as the e-stop does, unlatched.

One tick, in order:

1. E-stop latch: zero at once (no ramp), until `reset_estop`.
2. Mux: a fresh pilot command (received within `fresh_time`) beats a fresh
   policy command; none fresh is the watchdog case: the target is zero.
3. Static limits: v into [v_min, v_max], |ω| ≤ omega_max.
4. Perception: the freshest of tracks and raw laser counts as seeing. Older
   than `perception_timeout`: target zero (or creep, if configured).
5. Proximity, from every fresh track and laser detection (robot frame): in
   the half-plane of motion, a person within `stop_distance` and
   `stop_half_width` of the path blocks motion that way; one within
   `slow_distance` caps the speed that way. Rotation in place stays allowed
   unless `stop_rotation`.
6. Ramps: |v| grows at most `accel`, shrinks at most `decel`, ω changes at most
   `alpha`, over the real time since the last tick (at most `max_dt`). Only
   the e-stop and a stop-zone hard stop skip the decel ramp.

Bad input (non-finite, beyond the plausible range) is rejected, counted and
also withdraws that source's previous command: a source that sends garbage has
no say until it sends something valid.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from schemas.messages import Detections, EStop, Header, SafetyStatus, Tracks, Twist
from services.safety.config import SafetyConfig
from telesocial.logs import worth_logging
from telesocial.robot import ramp, slew

log = logging.getLogger(__name__)

Clock = Callable[[], float]
State = str  # one of SafetyStatus.state's literals


@dataclass(frozen=True)
class _Command:
    twist: Twist
    received: float


@dataclass(frozen=True)
class _Points:
    """Obstacle points (robot frame) of one perception message and when it came."""

    points: tuple[tuple[float, float], ...]
    received: float


def _finite(*values: float) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in values)


class SafetyLimiter:
    """Thread-safe: inputs come from subscription workers, ticks from a timer."""

    def __init__(self, config: SafetyConfig | None = None, clock: Clock = time.monotonic) -> None:
        self.config = config or SafetyConfig()
        self._clock = clock
        self._lock = threading.RLock()
        self.counters: dict[str, int] = {}
        self.estop_latched = False
        self.estop_reason = ""
        self.estop_origin = ""
        self._reset_state()

    def _reset_state(self) -> None:
        self._pilot: _Command | None = None
        self._policy: _Command | None = None
        self._tracks: _Points | None = None
        self._laser: _Points | None = None
        self._v = 0.0
        self._omega = 0.0
        self._last_tick: float | None = None
        self.state: State = "idle"
        self.source = ""
        self._winner: Twist | None = None
        self.reasons: list[str] = []
        self.nearest: float | None = None

    def _now(self, now: float | None) -> float:
        return self._clock() if now is None else now

    def _count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    # -- inputs ----------------------------------------------------------

    def _valid_twist(self, twist: Twist) -> bool:
        cfg = self.config
        return (
            _finite(twist.v, twist.omega)
            and abs(twist.v) <= cfg.max_plausible_v
            and abs(twist.omega) <= cfg.max_plausible_omega
        )

    def on_pilot(self, twist: Twist, now: float | None = None) -> bool:
        """A pilot teleop command; False if it was rejected."""
        with self._lock:
            return self._on_command("pilot", twist, self._now(now))

    def on_policy(self, twist: Twist, now: float | None = None) -> bool:
        """A policy command; False if it was rejected."""
        with self._lock:
            return self._on_command("policy", twist, self._now(now))

    def _on_command(self, source: str, twist: Twist, now: float) -> bool:
        if not self._valid_twist(twist):
            self._count(f"rejected_{source}")
            setattr(self, f"_{source}", None)
            rejected = self.counters[f"rejected_{source}"]
            if worth_logging(rejected):
                log.warning(
                    "rejected a %s command: v=%r omega=%r (%d so far)",
                    source,
                    twist.v,
                    twist.omega,
                    rejected,
                )
            return False
        self._count(source)
        if self.estop_latched:
            self._count("ignored_estopped")
        setattr(self, f"_{source}", _Command(twist, now))
        return True

    def on_tracks(self, tracks: Tracks, now: float | None = None) -> bool:
        """Tracked people (robot frame); False if the message was rejected."""
        points = [(t.x, t.y) for t in tracks.tracks]
        with self._lock:
            return self._on_points("tracks", points, self._now(now))

    def on_laser(self, detections: Detections, now: float | None = None) -> bool:
        """Raw laser people detections (robot frame); False if rejected."""
        points = [(d.x, d.y) for d in detections.detections]
        with self._lock:
            return self._on_points("laser", points, self._now(now))

    def _on_points(self, source: str, points: Iterable[tuple[float, float]], now: float) -> bool:
        pts = tuple(points)
        # One bad point rejects the whole frame: a frame missing a person is worse
        # than no frame (no frame ages into "blind" and stops; a partial one does not).
        if not all(_finite(x, y) for x, y in pts):
            self._count(f"rejected_{source}")
            return False
        self._count(source)
        setattr(self, f"_{source}", _Points(pts, now))
        return True

    def on_estop(self, message: EStop, now: float | None = None) -> bool:
        """A `safety/estop` message: engage, or reset only where configured to."""
        if message.engage:
            self.engage_estop(message.reason or "estop message", message.origin, now)
            return True
        if not self.config.reset_via_topic:
            with self._lock:
                self._count("ignored_topic_resets")
            log.warning("ignored an e-stop reset on the topic from %r", message.origin)
            return False
        self.reset_estop(message.reason, message.origin, now)
        return True

    def engage_estop(self, reason: str = "", origin: str = "", now: float | None = None) -> None:
        """Latch: zero from the next tick on, until `reset_estop`."""
        with self._lock:
            if not self.estop_latched:
                log.warning("E-STOP engaged by %r: %s", origin, reason)
            self.estop_latched = True
            self.estop_reason = reason
            self.estop_origin = origin
            self._count("estops")

    def reset_estop(self, reason: str = "", origin: str = "", now: float | None = None) -> bool:
        """Release the latch; True if it was engaged.

        Commands received before the reset are forgotten: motion resumes only on
        a command sent after it, ramping up from zero.
        """
        with self._lock:
            was = self.estop_latched
            self.estop_latched = False
            self.estop_reason = ""
            self.estop_origin = ""
            self._pilot = self._policy = None
            self._count("resets")
            log.warning("e-stop reset by %r (%s); it was %s", origin, reason, was)
            return was

    # -- the tick --------------------------------------------------------

    def tick(
        self, now: float | None = None, stamp: float | None = None, halt: str | None = None
    ) -> tuple[Twist, SafetyStatus]:
        """The base command for now, and the status that explains it.

        `stamp` (default `now`) is the outputs' header stamp; `halt`, a reason to
        stop at once (zero, no ramp) without latching.
        """
        with self._lock:
            now = self._now(now)
            stamp = now if stamp is None else stamp
            cfg = self.config
            dt = cfg.period if self._last_tick is None else now - self._last_tick
            dt = min(max(dt, 0.0), cfg.max_dt)
            self._last_tick = now
            self._count("ticks")
            reasons: list[str] = []
            if self.estop_latched or halt:
                self._v = self._omega = 0.0
                self._winner = None
                if self.estop_latched:
                    self._finish("estop", "", ["estop"], None)
                else:
                    self._finish("stopped", "", [str(halt)], None)
                return self._outputs(stamp)
            command = self._select(now)
            self._winner = None if command is None else command.twist
            if command is None:
                source, v_t, w_t = "", 0.0, 0.0
                reasons.append("no_command")
            else:
                source, v_t, w_t = command.twist.source or "", command.twist.v, command.twist.omega
            v_t, w_t = self._static_limits(v_t, w_t, reasons)
            seeing = self._seeing(now)
            if not seeing:
                v_t, w_t = self._blind(v_t, w_t, reasons)
            v_lo, v_hi, block_turn = self._proximity(now, v_t, reasons)
            if block_turn:
                w_t = 0.0
            v_t = min(max(v_t, v_lo), v_hi)
            # A stop-zone hard stop: motion towards the person ends now, not after a ramp.
            current = self._v
            if cfg.hard_stop and "stop_zone" in reasons:
                if (current > 0 and v_hi <= 0) or (current < 0 and v_lo >= 0):
                    current = 0.0
                    reasons.append("hard_stop")
            v = ramp(current, v_t, cfg.accel, cfg.decel, dt)
            w = slew(self._omega, w_t, cfg.alpha, dt)
            if abs(v - v_t) > 1e-9:
                reasons.append("accel" if abs(v_t) > abs(v) and v * v_t >= 0 else "decel")
            if abs(w - w_t) > 1e-9:
                reasons.append("alpha")
            self._v = 0.0 if abs(v) < 1e-9 else v
            self._omega = 0.0 if abs(w) < 1e-9 else w
            self._finish(self._state_of(command, reasons), source, reasons, self.nearest)
            return self._outputs(stamp)

    def _select(self, now: float) -> _Command | None:
        fresh = self.config.fresh_time
        for command in (self._pilot, self._policy):
            if command is not None and now - command.received <= fresh:
                return command
        return None

    def _static_limits(self, v: float, w: float, reasons: list[str]) -> tuple[float, float]:
        cfg = self.config
        if v > cfg.v_max:
            v = cfg.v_max
            reasons.append("v_max")
        elif v < cfg.v_min:
            v = cfg.v_min
            reasons.append("v_min")
        if abs(w) > cfg.omega_max:
            w = math.copysign(cfg.omega_max, w)
            reasons.append("omega_max")
        return v, w

    def _seeing(self, now: float) -> bool:
        newest = max(
            (p.received for p in (self._tracks, self._laser) if p is not None), default=None
        )
        return newest is not None and now - newest <= self.config.perception_timeout

    def _blind(self, v: float, w: float, reasons: list[str]) -> tuple[float, float]:
        cfg = self.config
        reasons.append("perception_stale")
        if cfg.stale_perception == "creep":
            reasons.append("creep")
            return (
                min(max(v, -cfg.creep_v), cfg.creep_v),
                min(max(w, -cfg.creep_omega), cfg.creep_omega),
            )
        return 0.0, 0.0

    def _points(self, now: float) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for source in (self._tracks, self._laser):
            if source is not None and now - source.received <= self.config.perception_timeout:
                out.extend(source.points)
        return out

    def _proximity(
        self, now: float, v_target: float, reasons: list[str]
    ) -> tuple[float, float, bool]:
        """Allowed [v_lo, v_hi] from the people around, and whether to stop turning."""
        cfg = self.config
        v_lo, v_hi = cfg.v_min, cfg.v_max
        points = self._points(now)
        self.nearest = min((math.hypot(x, y) for x, y in points), default=None)
        stop_ahead = stop_behind = False
        for x, y in points:
            d = math.hypot(x, y)
            if d >= cfg.slow_distance and d >= cfg.stop_distance:
                continue
            in_path = d < cfg.stop_distance and abs(y) < cfg.stop_half_width
            cap = self._slow_cap(d)
            if x > 0:
                stop_ahead |= in_path
                v_hi = min(v_hi, cap)
            elif x < 0:
                stop_behind |= in_path
                v_lo = max(v_lo, -cap)
        if stop_ahead:
            v_hi = 0.0
        if stop_behind:
            v_lo = 0.0
        moving_into = (stop_ahead and (v_target > 0 or self._v > 0)) or (
            stop_behind and (v_target < 0 or self._v < 0)
        )
        if moving_into:
            reasons.append("stop_zone")
        elif v_target > v_hi or v_target < v_lo:
            reasons.append("slow_zone")
        block_turn = cfg.stop_rotation and (stop_ahead or stop_behind)
        if block_turn and "stop_zone" not in reasons:
            reasons.append("stop_zone")
        return v_lo, v_hi, block_turn

    def _slow_cap(self, d: float) -> float:
        cfg = self.config
        if d <= cfg.stop_distance:
            return cfg.slow_min_v
        span = cfg.slow_distance - cfg.stop_distance
        frac = 1.0 if span <= 0 else min(1.0, (d - cfg.stop_distance) / span)
        return cfg.slow_min_v + (cfg.v_max - cfg.slow_min_v) * frac

    def _state_of(self, command: _Command | None, reasons: list[str]) -> State:
        moving = self._v != 0.0 or self._omega != 0.0
        if command is None:
            return "stopping" if moving else "idle"
        if "perception_stale" in reasons and "creep" not in reasons:
            return "stopping" if moving else "stopped"
        if "stop_zone" in reasons and not moving:
            return "stopped"
        return "limiting" if reasons else "ok"

    def _finish(self, state: State, source: str, reasons: list[str], nearest: float | None) -> None:
        self.state, self.source, self.reasons = state, source, reasons
        for reason in reasons:
            self._count(f"limit_{reason}")

    def _outputs(self, stamp: float) -> tuple[Twist, SafetyStatus]:
        winner = self._winner
        twist = Twist(
            header=Header(stamp=max(stamp, 0.0)),
            v=self._v,
            omega=self._omega,
            source=self.source or "safety",
            policy=winner.policy if winner is not None else "",
            artifact=winner.artifact if winner is not None else "",
            limits=list(self.reasons),
            acts_on=winner.header.stamp if winner is not None else None,
        )
        return twist, self.status(stamp)

    # -- reporting -------------------------------------------------------

    @property
    def output(self) -> tuple[float, float]:
        """The last (v, ω) sent to the base."""
        return self._v, self._omega

    def status(self, stamp: float | None = None) -> SafetyStatus:
        with self._lock:
            return SafetyStatus(
                header=Header(stamp=max(self._now(stamp), 0.0)),
                state=self.state,  # type: ignore[arg-type]
                source=self.source,
                reasons=list(self.reasons),
                estop_latched=self.estop_latched,
                nearest_person=self.nearest,
                counters=dict(self.counters),
            )

    def status_dict(self) -> dict[str, object]:
        """The status as plain data, for the control queryable's replies."""
        with self._lock:
            return {
                "state": self.state,
                "source": self.source,
                "reasons": list(self.reasons),
                "estop_latched": self.estop_latched,
                "estop_reason": self.estop_reason,
                "estop_origin": self.estop_origin,
                "output": {"v": self._v, "omega": self._omega},
                "nearest_person": self.nearest,
                "counters": dict(self.counters),
            }

    # -- the lockstep `Safety` protocol ----------------------------------

    def reset(self) -> None:
        """A new episode: forget commands, perception and motion; the latch stays."""
        with self._lock:
            self._reset_state()

    def limit(self, command: Twist, tracks: Tracks, laser: Detections, now: float) -> Twist:
        """Lockstep: feed one tick's inputs, then tick at the same instant."""
        self.on_tracks(tracks, now)
        self.on_laser(laser, now)
        if command.source == "pilot":
            self.on_pilot(command, now)
        else:
            self.on_policy(command, now)
        return self.tick(now)[0]
