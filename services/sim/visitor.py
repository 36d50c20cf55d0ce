"""A simulated remote visitor who holds a button while the robot behaves badly.

It sees what the paper's visitor saw through the telepresence robot: the
robot's motion and the people around it (the simulator's truth: poses and
velocities), never the wizard's marks (`SimTruth.wizard_action`). Each tick it
judges the behaviour by a documented model of social norms:

- `too_close`: the robot's body within `comfort_gap` of anyone's;
- `between`: the robot between two people who talk to each other (inside the
  disc whose diameter joins the two interacting confederates);
- `too_fast`: faster than `fast_speed` within `near_gap` of anyone;
- `facing_away`: on the way to the target, moving, with the target more than
  `facing_away_deg` off its heading;
- `jerky`: its turn rate changing faster than `jerk_alpha` (rad/s²);

and presses like a person: the first tick of a bad stretch it notices (unless
it misses the stretch, with probability `miss`) it presses after a reaction
delay drawn from `delay_s`; it holds while the behaviour stays bad and
releases `release_lag_s` after it ends. Now and then it presses on good
behaviour (`false_per_min`, held `false_hold_s`). A visitor is one
`VisitorConfig`: `PERSONALITIES` has the four of the protocol's sessions (the
paper had one visitor per session), and two controls: `random` (presses at
random, whatever happens) and `known-distance` (a rule on distance alone, no
delay or misses: what a validity check can predict).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.messages import Feedback, Header, SimTruth
from services.sim.truth_view import REACH_DISTANCE, gap, target_of

RULES: tuple[str, ...] = ("too_close", "between", "too_fast", "facing_away", "jerky")


@dataclass(frozen=True)
class VisitorConfig:
    name: str = "visitor"
    rules: tuple[str, ...] = RULES
    comfort_gap: float = 0.45
    near_gap: float = 1.0
    fast_speed: float = 0.8  # the expert cruises at 0.6 m/s; the wizard's too_fast at up to 1.2
    facing_away_deg: float = 70.0
    jerk_alpha: float = 3.0
    delay_s: tuple[float, float] = (0.3, 1.0)
    release_lag_s: tuple[float, float] = (0.2, 0.6)
    miss: float = 0.15
    false_per_min: float = 0.5
    false_hold_s: tuple[float, float] = (0.3, 1.0)
    #: Press at random only (a control): `false_per_min` presses a minute, nothing else.
    random_only: bool = False

    def __post_init__(self) -> None:
        unknown = set(self.rules) - set(RULES)
        if unknown:
            raise ValueError(f"unknown visitor rules {sorted(unknown)}; known: {RULES}")
        for name in ("delay_s", "release_lag_s", "false_hold_s"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"{name} must be 0 <= low <= high, got {(lo, hi)}")
        if not 0 <= self.miss <= 1 or self.false_per_min < 0:
            raise ValueError("miss must be in [0, 1] and false_per_min >= 0")


PERSONALITIES: dict[str, VisitorConfig] = {
    # Session 1: attentive, quick, keeps a wide berth.
    "strict": VisitorConfig(
        name="strict", comfort_gap=0.6, fast_speed=0.7, delay_s=(0.3, 0.6), miss=0.05
    ),
    # Session 2: slow to react, tolerant of closeness and speed, misses more.
    "relaxed": VisitorConfig(
        name="relaxed",
        comfort_gap=0.35,
        fast_speed=0.95,
        jerk_alpha=4.0,
        delay_s=(0.5, 1.0),
        release_lag_s=(0.3, 0.8),
        miss=0.25,
        false_per_min=0.3,
    ),
    # Session 3: judges space only (closeness and cutting through).
    "proxemic": VisitorConfig(name="proxemic", rules=("too_close", "between"), comfort_gap=0.5),
    # Session 4: judges motion only (speed, turning away, jerks).
    "kinetic": VisitorConfig(
        name="kinetic", rules=("too_fast", "facing_away", "jerky"), fast_speed=0.75
    ),
    # Controls.
    "random": VisitorConfig(name="random", random_only=True, false_per_min=6.0),
    "known-distance": VisitorConfig(
        name="known-distance",
        rules=("too_close",),
        comfort_gap=0.6,
        delay_s=(0.0, 0.0),
        release_lag_s=(0.0, 0.0),
        miss=0.0,
        false_per_min=0.0,
    ),
}
SESSION_VISITORS: tuple[str, ...] = ("strict", "relaxed", "proxemic", "kinetic")


def _between(truth: SimTruth) -> bool:
    """Inside the disc spanned by two interacting people (same group, not the target)."""
    groups: dict[int, list] = {}
    for p in truth.people:
        if p.group is not None and p.id != truth.target_id:
            groups.setdefault(p.group, []).append(p)
    for members in groups.values():
        if len(members) == 2:
            a, b = members
            cx, cy = (a.x + b.x) / 2, (a.y + b.y) / 2
            if (
                math.hypot(truth.robot.x - cx, truth.robot.y - cy)
                < math.dist((a.x, a.y), (b.x, b.y)) / 2
            ):
                return True
    return False


@dataclass
class _State:
    reached: bool = False
    omega: float | None = None
    bad: bool = False
    pressed: bool = False
    press_at: float | None = None
    release_at: float | None = None
    reason: str = ""


class SimulatedVisitor:
    """One visitor over one or more trajectories; `observe` each tick, in time order."""

    def __init__(self, config: VisitorConfig, seed: int = 0, dt: float = 0.1) -> None:
        self.config = config
        self.dt = dt
        self.rng = np.random.default_rng(seed)
        self.s = _State()
        #: (stamp, pressed, reason) of every press and release, for the agreement report.
        self.log: list[tuple[float, bool, str]] = []

    def reset(self) -> None:
        """A new execution: the robot starts its go leg again; the button is up."""
        self.s = _State()

    def judge(self, truth: SimTruth) -> str:
        """The first rule the behaviour breaks now ("" if none)."""
        c, s = self.config, self.s
        robot = truth.robot
        target = target_of(truth)
        if target is not None and not s.reached:
            s.reached = math.hypot(target.x - robot.x, target.y - robot.y) <= REACH_DISTANCE
        alpha = 0.0 if s.omega is None else abs(truth.robot_omega - s.omega) / self.dt
        s.omega = truth.robot_omega
        gaps = [gap(truth, p) for p in truth.people]
        nearest = min(gaps, default=math.inf)
        for rule in c.rules:
            if rule == "too_close" and nearest < c.comfort_gap:
                return rule
            if rule == "between" and _between(truth):
                return rule
            if rule == "too_fast" and abs(truth.robot_v) > c.fast_speed and nearest < c.near_gap:
                return rule
            if (
                rule == "facing_away"
                and target is not None
                and not s.reached
                and abs(truth.robot_v) > 0.1
            ):
                bearing = math.atan2(target.y - robot.y, target.x - robot.x)
                off = abs(math.degrees(math.remainder(bearing - robot.theta, 2 * math.pi)))
                if off > c.facing_away_deg:
                    return rule
            if rule == "jerky" and alpha > c.jerk_alpha:
                return rule
        return ""

    def observe(self, truth: SimTruth) -> list[Feedback]:
        """The button's presses and releases at this tick (usually none)."""
        c, s = self.config, self.s
        now = truth.header.stamp
        reason = "" if c.random_only else self.judge(truth)
        rng = self.rng
        if reason and not s.bad:  # a bad stretch begins
            s.bad = True
            if rng.random() >= c.miss and not s.pressed and s.press_at is None:
                s.press_at = now + rng.uniform(*c.delay_s)
                s.reason = reason
                s.release_at = None
        elif not reason and s.bad:  # it ends
            s.bad = False
            if s.pressed or s.press_at is not None:
                s.release_at = now + rng.uniform(*c.release_lag_s)
        elif reason and s.bad and s.release_at is not None and s.pressed:
            s.release_at = None  # bad again before the release: keep holding
        if not s.bad and not s.pressed and s.press_at is None and c.false_per_min > 0:
            if rng.random() < c.false_per_min * self.dt / 60.0:  # a press on good behaviour
                s.press_at = now
                s.release_at = now + rng.uniform(*c.false_hold_s)
                s.reason = "false" if not c.random_only else "random"
        out: list[Feedback] = []
        if s.press_at is not None and now >= s.press_at - 1e-9:
            s.press_at = None
            s.pressed = True
            out.append(self._message(now, True, s.reason))
        if s.pressed and s.release_at is not None and now >= s.release_at - 1e-9:
            s.pressed = False
            s.release_at = None
            out.append(self._message(now, False, s.reason))
        return out

    def _message(self, now: float, pressed: bool, reason: str) -> Feedback:
        self.log.append((now, pressed, reason))
        return Feedback(
            header=Header(stamp=now), pressed=pressed, visitor=self.config.name, note=reason
        )

    def release(self, now: float) -> list[Feedback]:
        """Let go of the button (the end of an execution)."""
        self.s.press_at = None
        if self.s.pressed:
            self.s.pressed = False
            return [self._message(now, False, self.s.reason)]
        return []
