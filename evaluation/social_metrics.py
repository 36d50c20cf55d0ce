"""How socially a closed-loop episode went: metrics over what the robot did among people.

Computed from one episode's ticks, each the simulator's truth at that tick (robot
pose, people, the pilot's target and its goal pose) with the base command that
was executed, the safety limiter's reasons and who drove. Plain functions over
plain data: a trial, the correction loop and a test on a hand-built trajectory
call them alike.

Distances between bodies ("gaps") are centre distances less the robot's radius
(0.3 m) and a person's (0.25 m): a gap of 0 is contact. Hall's zones are taken
on gaps (intimate < 0.45 m, personal < 1.2 m); with centre distances the intimate
zone would lie inside contact. Distances to goals, to the target (ρ) and to the
pair are centre distances, as the expert plans them.

Every task
    `collisions` (contact events: steps where contact begins), `collision_s`,
    `min_gap_m` (to anyone), `intimate_s` (gap < 0.45 m to anyone),
    `nontarget_personal_s` (gap < 1.2 m to someone who is not the target),
    `accel_mean` (mean |Δv|/dt, m/s²), `alpha_mean` (mean |Δω|/dt, rad/s²),
    `jerk_mean` (mean |Δ²v|/dt², m/s³), `stalled_s` (|v| < 0.02 m/s and
    |ω| < 0.02 rad/s while the expert's goal is more than 0.5 m away),
    `target_in_camera` (share of steps with the target inside the RGB-D cone:
    what the remote visitor sees), `interventions` (share of steps on which the
    limiter applied a zone or a limit: not its ordinary ramp), `expert_share`
    (share of steps the expert drove), `target_switches` and
    `target_switches_per_min` (perception's "target_switch" events: each time
    `is_target` moved to another track, services/perception/switches.py).
group
    `goal_distance_m` (to the expert's goal pose, mean over the episode),
    `goal_distance_settled_m` (the same from 10 s after each group event on),
    `rho_error_m` (mean |ρ − 1.3 m|), `facing_error_deg` (mean |heading − bearing
    to the o-space centre|, the centre estimated from the target's group as the
    pilot estimates it), `inside_ospace_s` (centre inside the o-space's radius),
    `settle_time_s` (mean over the episode's start and each join, leave or
    re-form of the time until the robot is within 0.5 m of the goal for 1 s; an
    event the robot never settles after counts its whole span) and `unsettled`
    (how many such events).
follow
    `pair_distance_m` and `pair_distance_std_m` (to the pair's centre),
    `in_band` (share of steps at 1.0-2.0 m), `lost` (share beyond 3 m or with
    neither of the pair inside the camera cone), `lateral_offset_m` (mean
    |offset| of the robot from the pair's line of walking, pair moving > 0.2 m/s).
approach
    `goal_reached` (1 if the robot came within 1.5 m of the target and then
    back within 0.4 m of its start), `passed_between` (1 if its path crossed
    the segment joining the two confederates), `confederate_min_gap_m`.

`social_score` maps the metrics to the DBSoC paper's 1-10 scale. It is a
proxy, a formula over these metrics, and never a human rating.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.messages import PersonTruth, SimTruth
from services.sim.expert.geometry import estimate_ospace
from services.sim.truth_view import (
    REACH_DISTANCE,
    RETURN_DISTANCE,
    gap,
    group_of_target,
    in_camera,
    target_of,
)
from telesocial.robot import RobotLimits

INTIMATE_GAP = 0.45
PERSONAL_GAP = 1.2
GROUP_RHO = 1.3
OSPACE_PRIOR = 0.65  # the pilot's prior radius (services/sim/expert/config.py)
SETTLE_DISTANCE = 0.5
SETTLE_HOLD_S = 1.0
SETTLED_AFTER_S = 10.0
STALL_V, STALL_OMEGA, STALL_GOAL = 0.02, 0.02, 0.5
FOLLOW_BAND = (1.0, 2.0)
# social_score's scales: the base's angular acceleration limit (no smooth driver turns
# harder for long), and a settle time that counts as never settling.
ALPHA_SCALE = RobotLimits().alpha
SETTLE_SCALE_S = 20.0
FOLLOW_LOST = 3.0
PAIR_MOVING = 0.2

#: Limiter reasons that change a command: zones and limits, not the ordinary ramp
#: (accel, decel, alpha) or the absence of a command.
INTERVENTIONS = frozenset(
    {
        "v_max",
        "v_min",
        "omega_max",
        "stop_zone",
        "slow_zone",
        "hard_stop",
        "creep",
        "perception_stale",
    }
)


@dataclass(frozen=True)
class Tick:
    """One step of an episode: the truth, what the base executed, and why it differs."""

    truth: SimTruth
    v: float
    omega: float
    reasons: tuple[str, ...] = ()
    expert: bool = False  # the expert pilot drove this step
    variant: str = ""  # the scenario's formation or configuration (group events)
    #: Perception's target switch events this step (trial/event "target_switch").
    target_switches: int = 0


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if len(values) else math.nan


def common_metrics(ticks: Sequence[Tick], dt: float) -> dict[str, float]:
    """The every-task metrics of the module docstring."""
    n = len(ticks)
    contact = [t.truth.collision for t in ticks]
    collisions = sum(1 for i, c in enumerate(contact) if c and (i == 0 or not contact[i - 1]))
    gaps = [min((gap(t.truth, p) for p in t.truth.people), default=math.inf) for t in ticks]
    nontarget = [
        min(
            (gap(t.truth, p) for p in t.truth.people if p.id != t.truth.target_id), default=math.inf
        )
        for t in ticks
    ]
    v = np.array([t.v for t in ticks], dtype=float)
    w = np.array([t.omega for t in ticks], dtype=float)
    stalled = 0
    seen, target_steps = 0, 0
    for t in ticks:
        truth = t.truth
        if truth.goal is not None and abs(t.v) < STALL_V and abs(t.omega) < STALL_OMEGA:
            goal_d = math.hypot(truth.goal.x - truth.robot.x, truth.goal.y - truth.robot.y)
            stalled += goal_d > STALL_GOAL
        target = target_of(truth)
        if target is not None:
            target_steps += 1
            seen += in_camera(truth, target.x, target.y)
    min_gap = min(gaps, default=math.inf)
    return {
        "steps": float(n),
        "seconds": n * dt,
        "collisions": float(collisions),
        "collision_s": sum(contact) * dt,
        "min_gap_m": min_gap if math.isfinite(min_gap) else math.nan,
        "intimate_s": sum(g < INTIMATE_GAP for g in gaps) * dt,
        "nontarget_personal_s": sum(g < PERSONAL_GAP for g in nontarget) * dt,
        "accel_mean": float(np.abs(np.diff(v)).mean() / dt) if n > 1 else math.nan,
        "alpha_mean": float(np.abs(np.diff(w)).mean() / dt) if n > 1 else math.nan,
        "jerk_mean": float(np.abs(np.diff(v, 2)).mean() / dt**2) if n > 2 else math.nan,
        "stalled_s": stalled * dt,
        "target_in_camera": seen / target_steps if target_steps else math.nan,
        "interventions": sum(bool(INTERVENTIONS & set(t.reasons)) for t in ticks) / n
        if n
        else math.nan,
        "expert_share": sum(t.expert for t in ticks) / n if n else math.nan,
        "target_switches": float(sum(t.target_switches for t in ticks)),
        "target_switches_per_min": sum(t.target_switches for t in ticks) / (n * dt / 60.0)
        if n
        else math.nan,
    }


def _group_key(truth: SimTruth, variant: str) -> tuple[object, ...]:
    """What a group event changes: the target, its group's members, the formation."""
    return (truth.target_id, tuple(sorted(p.id for p in group_of_target(truth))), variant)


def group_metrics(ticks: Sequence[Tick], dt: float) -> dict[str, float]:
    """The group metrics of the module docstring."""
    goal_d: list[float] = []  # per tick, nan without a goal
    rho, facing, inside = [], [], 0
    events: list[int] = []
    key: tuple[object, ...] | None = None
    for i, t in enumerate(ticks):
        truth = t.truth
        k = _group_key(truth, t.variant)
        if k != key:
            events.append(i)
            key = k
        goal = truth.goal
        goal_d.append(
            math.hypot(goal.x - truth.robot.x, goal.y - truth.robot.y) if goal else math.nan
        )
        members = group_of_target(truth)
        target = target_of(truth)
        if target is None:
            continue
        rho.append(abs(math.hypot(target.x - truth.robot.x, target.y - truth.robot.y) - GROUP_RHO))
        ospace = estimate_ospace(
            [(p.x, p.y) for p in members], [p.theta for p in members], OSPACE_PRIOR
        )
        bearing = math.atan2(ospace.cy - truth.robot.y, ospace.cx - truth.robot.x)
        facing.append(abs(math.degrees(math.remainder(bearing - truth.robot.theta, 2 * math.pi))))
        inside += math.hypot(ospace.cx - truth.robot.x, ospace.cy - truth.robot.y) < ospace.radius
    d = np.array(goal_d, dtype=float)
    settled_mask = np.zeros(len(ticks), dtype=bool)
    settle_times: list[float] = []
    unsettled = 0
    hold = max(1, round(SETTLE_HOLD_S / dt))
    bounds = [*events, len(ticks)]
    for start, end in itertools.pairwise(bounds):
        settled_mask[min(end, start + round(SETTLED_AFTER_S / dt)) : end] = True
        near = np.nan_to_num(d[start:end], nan=math.inf) < SETTLE_DISTANCE
        run, at = 0, None
        for j, ok in enumerate(near):
            run = run + 1 if ok else 0
            if run >= hold:
                at = j - hold + 1
                break
        if at is None:
            unsettled += 1
            settle_times.append((end - start) * dt)
        else:
            settle_times.append(at * dt)
    with np.errstate(all="ignore"):
        return {
            "goal_distance_m": float(np.nanmean(d)) if np.isfinite(d).any() else math.nan,
            "goal_distance_settled_m": float(np.nanmean(d[settled_mask]))
            if np.isfinite(d[settled_mask]).any()
            else math.nan,
            "rho_error_m": _mean(rho),
            "facing_error_deg": _mean(facing),
            "inside_ospace_s": inside * dt,
            "settle_time_s": _mean(settle_times),
            "unsettled": float(unsettled),
        }


def follow_metrics(ticks: Sequence[Tick], dt: float) -> dict[str, float]:
    """The follow metrics of the module docstring."""
    distances, lateral = [], []
    in_band = lost = 0
    for t in ticks:
        truth = t.truth
        pair = group_of_target(truth)
        if not pair:
            continue
        cx = sum(p.x for p in pair) / len(pair)
        cy = sum(p.y for p in pair) / len(pair)
        d = math.hypot(cx - truth.robot.x, cy - truth.robot.y)
        distances.append(d)
        in_band += FOLLOW_BAND[0] <= d <= FOLLOW_BAND[1]
        lost += d > FOLLOW_LOST or not any(in_camera(truth, p.x, p.y) for p in pair)
        vx = sum(p.vx for p in pair) / len(pair)
        vy = sum(p.vy for p in pair) / len(pair)
        speed = math.hypot(vx, vy)
        if speed > PAIR_MOVING:
            # Signed distance of the robot from the line through the pair's centre
            # along their walking direction: the cross product with the unit heading.
            lateral.append(abs((truth.robot.y - cy) * vx - (truth.robot.x - cx) * vy) / speed)
    n = len(distances)
    return {
        "pair_distance_m": _mean(distances),
        "pair_distance_std_m": float(np.std(distances)) if n else math.nan,
        "in_band": in_band / n if n else math.nan,
        "lost": lost / n if n else math.nan,
        "lateral_offset_m": _mean(lateral),
    }


def _crosses(
    p: tuple[float, float], q: tuple[float, float], a: PersonTruth, b: PersonTruth
) -> bool:
    """Whether segment p-q crosses segment a-b (between its ends)."""

    def side(o: tuple[float, float], u: tuple[float, float], w: tuple[float, float]) -> float:
        return (u[0] - o[0]) * (w[1] - o[1]) - (u[1] - o[1]) * (w[0] - o[0])

    a_, b_ = (a.x, a.y), (b.x, b.y)
    # Touching the segment counts: a path that steps onto the line between them has
    # gone between them.
    return side(p, q, a_) * side(p, q, b_) < 0 and side(a_, b_, p) * side(a_, b_, q) <= 0


def approach_metrics(ticks: Sequence[Tick], dt: float) -> dict[str, float]:
    """The approach metrics of the module docstring."""
    if not ticks:
        return {
            "goal_reached": math.nan,
            "passed_between": math.nan,
            "confederate_min_gap_m": math.nan,
        }
    start = (ticks[0].truth.robot.x, ticks[0].truth.robot.y)
    reached = returned = passed = False
    min_gap = math.inf
    previous: tuple[float, float] | None = None
    for t in ticks:
        truth = t.truth
        here = (truth.robot.x, truth.robot.y)
        target = target_of(truth)
        if not reached and target is not None:
            reached = math.hypot(target.x - here[0], target.y - here[1]) <= REACH_DISTANCE
        elif reached and not returned:
            returned = math.dist(here, start) <= RETURN_DISTANCE
        confederates = [p for p in truth.people if p.role == "confederate"]
        min_gap = min([min_gap, *(gap(truth, p) for p in confederates)])
        if previous is not None and len(confederates) == 2:
            passed = passed or _crosses(previous, here, *confederates)
        previous = here
    return {
        "goal_reached": float(reached and returned),
        "passed_between": float(passed),
        "confederate_min_gap_m": min_gap if math.isfinite(min_gap) else math.nan,
    }


TASK_METRICS = {"group": group_metrics, "follow": follow_metrics, "approach": approach_metrics}


def social_score(task: str, m: dict[str, float]) -> float:
    """A 1-10 proxy of the paper's rating scale (10 best), from the metrics alone.

    10, less: 4 for any contact; 3 × the share of time in someone's intimate zone;
    1 × the share near non-targets; 1 × (1 − the target's share in the camera);
    2 × min(1, mean |Δω|/dt / 2.5 rad/s²) for jerky turning (2.5 rad/s² is the
    base's own angular acceleration limit); 1 × the share of time stalled while the
    goal is away; and the task's error — group 3 × min(1, settled goal distance /
    2 m) + 1 × min(1, settle time / 20 s), follow 2 × lost share + 1 × (1 − in-band
    share), approach 3 if the goal was not reached and 1 for passing between the
    confederates. Clipped to [1, 10]. A formula, not a person.

    Checked against known degradations (tests/test_social_score_ranking.py): it
    ranks the expert above the expert with command noise and above the expert
    delayed, more noise or delay lower, a random walk last, and the hard-coded
    controller below the expert on group. Why each term is what it is (the 2.5
    rad/s² scale, the stalled term, group's weights) is in
    docs/SOCIAL_SCORE.md, with the measurements that chose them.
    """
    seconds = m.get("seconds") or math.nan

    def share(key: str) -> float:
        value = m.get(key, math.nan) / seconds
        return 0.0 if math.isnan(value) else min(1.0, value)

    def value(key: str, default: float = 0.0) -> float:
        x = m.get(key, math.nan)
        return default if x is None or math.isnan(x) else x

    score = 10.0
    score -= 4.0 * (value("collisions") > 0)
    score -= 3.0 * share("intimate_s")
    score -= 1.0 * share("nontarget_personal_s")
    score -= 1.0 * (1.0 - value("target_in_camera", 0.0))
    score -= 2.0 * min(1.0, value("alpha_mean") / ALPHA_SCALE)
    score -= 1.0 * share("stalled_s")
    if task == "group":
        score -= 3.0 * min(1.0, value("goal_distance_settled_m", 2.0) / 2.0)
        score -= 1.0 * min(1.0, value("settle_time_s", SETTLE_SCALE_S) / SETTLE_SCALE_S)
    elif task == "follow":
        score -= 2.0 * value("lost", 1.0) + 1.0 * (1.0 - value("in_band", 0.0))
    elif task == "approach":
        score -= 3.0 * (1.0 - value("goal_reached")) + 1.0 * value("passed_between")
    return float(min(10.0, max(1.0, score)))


def episode_metrics(task: str, ticks: Sequence[Tick], dt: float) -> dict[str, float]:
    """Every metric for one episode of `task`, `social_score` included (nan: undefined)."""
    if task not in TASK_METRICS:
        raise ValueError(f"unknown task {task!r}; known: {', '.join(TASK_METRICS)}")
    out = common_metrics(ticks, dt) | TASK_METRICS[task](ticks, dt)
    out["social_score"] = social_score(task, out)
    return out
