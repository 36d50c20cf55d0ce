"""How good a demonstrator the expert pilot is: closed-loop episodes with the real world.

    .venv/bin/python -m evaluation.expert_quality --episodes 50 --task group|follow|approach|all \
        [--seed 0] [--json OUT.json] [--md OUT.md] [--set KEY=VALUE ...]

The pilot drives the world directly (no sensors, perception or safety in the loop:
this measures the demonstrator, not the stack), with its human imperfections on (the
PilotConfig defaults) and Wizard-of-Oz off unless --set says otherwise. The base's
limits (v_max, accelerations, ...) are the world's RobotLimits, copied into the pilot's
config as the stepper does (pilot_for_base): --set cannot make them disagree.

Metrics, per task, and how they are defined:

group
    A *re-plan* is a step where the chosen spot's position moves by more than GOAL_JUMP
    (the goal's heading turning with the o-space does not count). A step is *settled*
    when its goal has been held for SETTLE_TIME (5 s) — which also leaves out the first
    3 s after every re-plan. On settled steps: the distance from the robot to the chosen
    spot, and the facing error |robot heading - bearing to the o-space centre|, the
    centre being the scenario's true one (`state.groups`), not the pilot's estimate.
    Pass: median distance <= 0.15 m and median facing error <= 10°.
    Also reported: the same medians under the other reading of "settled" (>= 3 s after a
    re-plan, in goal periods that last >= 5 s), and how long the robot takes to reach a
    new spot (within 0.15 m and 10°) and how often it gets there before the next re-plan.
follow
    The distance from the robot to the pair's centre (the mean of the two people's true
    positions), every step. *In sensor range*: at least one of the pair within the
    laser's range (0.1-8 m) and inside the RGB-D camera's view (58° FOV, 0.5-4.5 m), i.e.
    that person can be both tracked and seen. The longest run of steps out of range, per
    episode. Pass: mean distance in 1.3 ± 0.3 m and no episode with a run over 2 s.
    Also reported: the share of steps on which the pair walks faster than the robot's top
    speed (nobody could follow at 1.3 m then).
approach
    No threshold of its own: whether the robot came back (the scenario ended the episode),
    the time it took, its distance to the target while waiting, and how deep it went
    into the confederates' o-space (the disc inside them).
all tasks
    Collisions (steps with state.collision: the robot's disc overlaps a person's) and
    furniture contacts (steps on which it overlaps a furniture leg's disc, which the world
    does not stop); pass: none of either. The pilot's cost: wall time of
    act() per call, and of the whole world + pilot step (× real time).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.sim.expert import ExpertPilot, PilotConfig
from services.sim.expert.navigator import CLUTTER_RADIUS
from services.sim.sensors import LaserConfig, RgbdConfig, RgbdDetector
from services.sim.state import TASKS, Task, WorldState, to_robot_frame, wrap_angle
from services.sim.stepper import SimConfig, pilot_for_base
from services.sim.world import World, WorldConfig
from telesocial.config import from_dict, to_dict, with_overrides

log = logging.getLogger(__name__)

Goal = tuple[float, float, float] | None

#: A goal whose position moves more than this between steps was re-planned.
GOAL_JUMP = 0.05
#: Steps count as settled once their goal has held this long...
SETTLE_TIME = 5.0
#: ...or, in the other reading, this long into a goal period lasting SETTLE_TIME.
SETTLE_SKIP = 3.0
#: Acceptance thresholds.
GROUP_MAX_DISTANCE = 0.15
GROUP_MAX_FACING_DEG = 10.0
FOLLOW_DISTANCE = (1.0, 1.6)
FOLLOW_MAX_OUT_OF_RANGE = 2.0


@dataclass
class EpisodeResult:
    task: str
    seed: int
    episode: int
    variant: str
    steps: int = 0
    collisions: int = 0
    #: Steps on which the robot's disc overlaps a furniture leg's.
    furniture_contacts: int = 0
    #: act() and world.step wall time per call, µs.
    act_us: list[float] = field(default_factory=list)
    world_us: list[float] = field(default_factory=list)
    # group
    settled_distance: list[float] = field(default_factory=list)
    settled_facing_deg: list[float] = field(default_factory=list)
    alt_distance: list[float] = field(default_factory=list)
    alt_facing_deg: list[float] = field(default_factory=list)
    replans: int = 0
    #: Seconds from each re-plan to reaching the spot; None where the next re-plan came first.
    arrivals: list[float | None] = field(default_factory=list)
    # follow
    pair_distance: list[float] = field(default_factory=list)
    longest_out_of_range: float = 0.0
    in_range_fraction: float = 1.0
    pair_too_fast_fraction: float = 0.0
    # approach
    returned: bool = False
    duration: float = 0.0
    wait_distance: float = math.nan
    ospace_intrusion: float = 0.0

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "task": self.task,
            "seed": self.seed,
            "episode": self.episode,
            "variant": self.variant,
            "steps": self.steps,
            "collisions": self.collisions,
            "furniture_contacts": self.furniture_contacts,
            "act_us_mean": round(_mean(self.act_us), 1),
        }
        if self.task == "group":
            out |= {
                "settled_steps": len(self.settled_distance),
                "median_distance": _median(self.settled_distance),
                "median_facing_deg": _median(self.settled_facing_deg),
                "replans": self.replans,
            }
        elif self.task == "follow":
            out |= {
                "mean_distance": _mean(self.pair_distance),
                "longest_out_of_range_s": round(self.longest_out_of_range, 2),
                "in_range_fraction": round(self.in_range_fraction, 4),
                "pair_too_fast_fraction": round(self.pair_too_fast_fraction, 3),
            }
        else:
            out |= {
                "returned": self.returned,
                "duration_s": round(self.duration, 1),
                "wait_distance": self.wait_distance,
                "ospace_intrusion": round(self.ospace_intrusion, 3),
            }
        return out


def _mean(xs: Sequence[float]) -> float:
    return float(statistics.fmean(xs)) if xs else math.nan


def _median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs)) if xs else math.nan


def _percentile(xs: Sequence[float], q: float) -> float:
    if not xs:
        return math.nan
    ordered = sorted(xs)
    return float(ordered[min(len(ordered) - 1, int(q * len(ordered)))])


class SensorRange:
    """Whether a world point could be both tracked (laser) and seen (RGB-D) by the robot."""

    def __init__(self) -> None:
        self.laser = LaserConfig()
        self.rgbd = RgbdDetector(RgbdConfig())

    def covers(self, state: WorldState, x: float, y: float) -> bool:
        rx, ry = to_robot_frame(state.robot, x, y)
        d = math.hypot(rx, ry)
        return self.laser.range_min <= d <= self.laser.range_max and self.rgbd.in_view(rx, ry)


def run_episode(
    task: Task,
    seed: int,
    episode: int,
    pilot_config: PilotConfig,
    world_config: WorldConfig | None = None,
) -> EpisodeResult:
    """One closed-loop episode of the pilot in the world, measured."""
    world = World(task, world_config, seed=seed)
    state = world.reset(seed=seed, episode=episode)
    # The base's limits come from the world (RobotLimits), as in the stepper.
    pilot_config = pilot_for_base(SimConfig(world=world.config, pilot=pilot_config))
    pilot = ExpertPilot(task, pilot_config, seed=seed)
    pilot.reset(state, seed=seed * 100_003 + episode)
    result = EpisodeResult(task=task, seed=seed, episode=episode, variant=world.variant)
    measure = MEASURES[task](world.config.dt, pilot_config)
    clock = time.perf_counter
    while not world.done:
        started = clock()
        action = pilot.act(state)
        acted = clock()
        state = world.step(action.v, action.omega)
        stepped = clock()
        result.act_us.append((acted - started) * 1e6)
        result.world_us.append((stepped - acted) * 1e6)
        result.steps += 1
        result.collisions += int(state.collision)
        result.furniture_contacts += int(touches_furniture(state))
        # Measured on the state the step led to, against the goal steered to during it.
        measure.observe(state, action.goal, pilot)
    measure.finish(result, world, pilot)
    return result


def touches_furniture(state: WorldState) -> bool:
    """Whether the robot's disc overlaps a furniture leg's (the world lets it: legs are
    only there for the laser, so the measure has to look)."""
    reach = state.robot.radius + CLUTTER_RADIUS
    x, y = state.robot.x, state.robot.y
    return any((lx - x) ** 2 + (ly - y) ** 2 < reach * reach for lx, ly in state.clutter)


class GroupMeasure:
    def __init__(self, dt: float, cfg: PilotConfig) -> None:
        self.dt = dt
        self.goal: Goal = None
        self.period = -1
        self.age = 0.0
        #: Per step: (goal period, goal age, distance to the spot, facing error in degrees).
        self.rows: list[tuple[int, float, float, float]] = []

    def observe(self, state: WorldState, goal: Goal, pilot: Any) -> None:
        group = state.group_of(state.target_id) if state.target_id is not None else None
        if goal is None or group is None:
            self.goal = None
            return
        last = self.goal
        if last is None or math.hypot(goal[0] - last[0], goal[1] - last[1]) > GOAL_JUMP:
            self.period += 1
            self.age = 0.0
        else:
            self.age += self.dt
        self.goal = goal
        robot = state.robot
        centre = math.atan2(group.cy - robot.y, group.cx - robot.x)
        facing = abs(math.degrees(wrap_angle(centre - robot.theta)))
        self.rows.append(
            (self.period, self.age, math.hypot(goal[0] - robot.x, goal[1] - robot.y), facing)
        )

    def finish(self, result: EpisodeResult, world: World, pilot: Any) -> None:
        lasting: dict[int, float] = {}
        for period, age, _, _ in self.rows:
            lasting[period] = max(lasting.get(period, 0.0), age)
        arrived: dict[int, float] = {}
        for period, age, distance, facing in self.rows:
            if age >= SETTLE_TIME - 1e-9:
                result.settled_distance.append(distance)
                result.settled_facing_deg.append(facing)
            if age >= SETTLE_SKIP - 1e-9 and lasting[period] >= SETTLE_TIME - 1e-9:
                result.alt_distance.append(distance)
                result.alt_facing_deg.append(facing)
            ok = distance <= GROUP_MAX_DISTANCE and facing <= GROUP_MAX_FACING_DEG
            if ok and period not in arrived:
                arrived[period] = age
        result.replans = len(lasting)
        result.arrivals = [arrived.get(period) for period in sorted(lasting)]


class FollowMeasure:
    def __init__(self, dt: float, cfg: PilotConfig) -> None:
        self.dt = dt
        self.v_max = cfg.v_max
        self.sensors = SensorRange()
        self.distance: list[float] = []
        # Counted in steps: a sum of 0.1 s steps drifts (20 of them are 2.0000000000000004).
        self.run = 0
        self.longest = 0
        self.in_range = 0
        self.too_fast = 0

    def observe(self, state: WorldState, goal: Goal, pilot: Any) -> None:
        group = state.group_of(state.target_id) if state.target_id is not None else None
        pair = [p for p in state.people if group is not None and p.id in group.members]
        if not pair:
            return
        cx = sum(p.x for p in pair) / len(pair)
        cy = sum(p.y for p in pair) / len(pair)
        speed = math.hypot(sum(p.vx for p in pair), sum(p.vy for p in pair)) / len(pair)
        self.too_fast += speed > self.v_max
        self.distance.append(math.hypot(cx - state.robot.x, cy - state.robot.y))
        if any(self.sensors.covers(state, p.x, p.y) for p in pair):
            self.in_range += 1
            self.run = 0
        else:
            self.run += 1
            self.longest = max(self.longest, self.run)

    def finish(self, result: EpisodeResult, world: World, pilot: Any) -> None:
        steps = max(1, len(self.distance))
        result.pair_distance = self.distance
        result.longest_out_of_range = round(self.longest * self.dt, 6)
        result.in_range_fraction = self.in_range / steps
        result.pair_too_fast_fraction = self.too_fast / steps


class ApproachMeasure:
    def __init__(self, dt: float, cfg: PilotConfig) -> None:
        self.waits: list[float] = []
        self.intrusion = 0.0

    def observe(self, state: WorldState, goal: Goal, pilot: Any) -> None:
        robot = state.robot
        target = state.person(state.target_id) if state.target_id is not None else None
        if pilot.leg == "wait" and target is not None:
            self.waits.append(math.hypot(target.x - robot.x, target.y - robot.y))
        for group in state.groups:
            depth = group.radius - math.hypot(group.cx - robot.x, group.cy - robot.y)
            self.intrusion = max(self.intrusion, depth)

    def finish(self, result: EpisodeResult, world: World, pilot: Any) -> None:
        result.returned = world.scenario.done(world.state)
        result.duration = world.seconds
        result.wait_distance = _median(self.waits)
        result.ospace_intrusion = self.intrusion


MEASURES: dict[str, Any] = {
    "group": GroupMeasure,
    "follow": FollowMeasure,
    "approach": ApproachMeasure,
}


def summarise(task: str, results: list[EpisodeResult]) -> dict[str, Any]:
    """Pooled figures over a task's episodes, with pass/fail where there is a threshold."""
    act = [x for r in results for x in r.act_us]
    world = [x for r in results for x in r.world_us]
    steps = sum(r.steps for r in results)
    collisions = sum(r.collisions for r in results)
    contacts = sum(r.furniture_contacts for r in results)
    out: dict[str, Any] = {
        "episodes": len(results),
        "steps": steps,
        "collisions": collisions,
        "furniture_contacts": contacts,
        "act_us_mean": round(_mean(act), 1),
        "act_us_p99": round(_percentile(act, 0.99), 1),
        "world_us_mean": round(_mean(world), 1),
        "x_real_time_world_plus_pilot": round(1e5 / (_mean(act) + _mean(world))),
    }
    checks = {"no collisions": collisions == 0, "no furniture contacts": contacts == 0}
    if task == "group":
        dist = [x for r in results for x in r.settled_distance]
        face = [x for r in results for x in r.settled_facing_deg]
        arrivals = [a for r in results for a in r.arrivals]
        reached = [a for a in arrivals if a is not None]
        out |= {
            "settled_fraction": round(len(dist) / max(1, steps), 3),
            "median_distance": round(_median(dist), 3),
            "p90_distance": round(_percentile(dist, 0.9), 3),
            "median_facing_deg": round(_median(face), 2),
            "p90_facing_deg": round(_percentile(face, 0.9), 1),
            "alt_median_distance": round(_median([x for r in results for x in r.alt_distance]), 3),
            "alt_median_facing_deg": round(
                _median([x for r in results for x in r.alt_facing_deg]), 2
            ),
            "replans_per_episode": round(_mean([r.replans for r in results]), 1),
            "spots_reached_fraction": round(len(reached) / max(1, len(arrivals)), 3),
            "median_time_to_reach_s": round(_median(reached), 1),
        }
        checks["median distance <= 0.15 m"] = out["median_distance"] <= GROUP_MAX_DISTANCE
        checks["median facing <= 10°"] = out["median_facing_deg"] <= GROUP_MAX_FACING_DEG
    elif task == "follow":
        dist = [x for r in results for x in r.pair_distance]
        longest = [r.longest_out_of_range for r in results]
        out |= {
            "mean_distance": round(_mean(dist), 3),
            "sd_distance": round(statistics.pstdev(dist), 3) if dist else math.nan,
            "p10_distance": round(_percentile(dist, 0.1), 3),
            "p90_distance": round(_percentile(dist, 0.9), 3),
            "in_range_fraction": round(_mean([r.in_range_fraction for r in results]), 4),
            "longest_out_of_range_s": round(max(longest, default=0.0), 1),
            "episodes_out_over_2s": sum(x > FOLLOW_MAX_OUT_OF_RANGE for x in longest),
            "pair_too_fast_fraction": round(_mean([r.pair_too_fast_fraction for r in results]), 3),
        }
        lo, hi = FOLLOW_DISTANCE
        checks["mean distance in 1.3 ± 0.3 m"] = lo <= out["mean_distance"] <= hi
        checks["never > 2 s out of range"] = out["episodes_out_over_2s"] == 0
    else:
        waits = [r.wait_distance for r in results if not math.isnan(r.wait_distance)]
        out |= {
            "returned_fraction": round(_mean([float(r.returned) for r in results]), 3),
            "median_duration_s": round(_median([r.duration for r in results]), 1),
            "median_wait_distance": round(_median(waits), 3),
            "max_ospace_intrusion": round(max((r.ospace_intrusion for r in results), default=0), 3),
        }
    out["checks"] = checks
    out["pass"] = all(checks.values())
    return out


def evaluate(
    tasks: Sequence[Task],
    episodes: int,
    seed: int,
    pilot_config: PilotConfig,
    progress: bool = True,
) -> dict[str, Any]:
    """Every task's episodes: their summaries and per-episode rows."""
    report: dict[str, Any] = {"seed": seed, "episodes": episodes, "pilot": to_dict(pilot_config)}
    for task in tasks:
        results = []
        for episode in range(episodes):
            result = run_episode(task, seed, episode, pilot_config)
            results.append(result)
            if progress:
                line = _progress_line(result)
                print(f"[{task} {episode + 1}/{episodes}] {line}", file=sys.stderr)
        report[task] = {
            "summary": summarise(task, results),
            "episodes": [r.summary() for r in results],
        }
    return report


def _progress_line(result: EpisodeResult) -> str:
    row = result.summary()
    keys = [k for k in row if k not in ("task", "seed", "episode")]
    return " ".join(f"{k}={_fmt(row[k])}" for k in keys)


def _fmt(value: Any) -> str:
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def table(report: dict[str, Any]) -> str:
    """The summaries as a Markdown table: one row per figure, one column per task."""
    tasks = [t for t in TASKS if t in report]
    rows: dict[str, dict[str, str]] = {}
    for task in tasks:
        for key, value in report[task]["summary"].items():
            if key == "checks":
                for name, ok in value.items():
                    rows.setdefault(f"check: {name}", {})[task] = "PASS" if ok else "FAIL"
            else:
                rows.setdefault(key, {})[task] = _fmt(value)
    lines = [f"| figure | {' | '.join(tasks)} |", f"|---|{'---|' * len(tasks)}"]
    lines += [f"| {k} | {' | '.join(c.get(t, '') for t in tasks)} |" for k, c in rows.items()]
    return "\n".join(lines)


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """`key=value` pairs (values as JSON, else strings) for PilotConfig overrides."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, _, raw = pair.partition("=")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def add_pilot_overrides(parser: argparse.ArgumentParser) -> None:
    """`--set KEY=VALUE ...`: PilotConfig overrides (read with `parse_overrides`)."""
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="PilotConfig overrides, e.g. reaction_delay_max=0.4 (services/sim/expert/config.py)",
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Closed-loop quality of the expert pilot.")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per task (50)")
    parser.add_argument(
        "--task", choices=[*TASKS, "all"], default="all", help="which task's expert (all)"
    )
    parser.add_argument("--seed", type=int, default=0, help="run seed of the episodes (0)")
    parser.add_argument("--json", type=Path, help="write the full report here")
    parser.add_argument("--md", type=Path, help="write the summary table here")
    add_pilot_overrides(parser)
    parser.add_argument("--quiet", action="store_true", help="no per-episode progress")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    config = with_overrides(from_dict(PilotConfig, {}), parse_overrides(args.set))
    tasks: list[Task] = list(TASKS) if args.task == "all" else [args.task]
    started = time.perf_counter()
    report = evaluate(tasks, args.episodes, args.seed, config, progress=not args.quiet)
    report["wall_seconds"] = round(time.perf_counter() - started, 1)
    summary = table(report)
    passed = all(report[t]["summary"]["pass"] for t in tasks)
    print(summary)
    print(f"\n{'PASS' if passed else 'FAIL'} ({report['wall_seconds']} s)")
    from telesocial.provenance import command_line, made, markdown_block

    record = made(command_line(argv, "python -m evaluation.expert_quality"))
    if args.json:
        args.json.write_text(json.dumps({**record, **report}, indent=2, default=str))
    if args.md:
        args.md.write_text(f"# Expert pilot quality\n\n{markdown_block(record)}\n{summary}\n")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
