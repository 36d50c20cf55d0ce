"""`telesocial floor`: what part of Table I's test MSE no track-reading policy can remove.

The demonstrations are re-run in lockstep from their file's own task, seed, steps
and perception (a collection is deterministic: the re-run's pilot commands are
checked against the file's, step by step), and at each step three references
are scored against the recorded command, the label Table I is scored on:

- **noise**: the command had the pilot's hand not wobbled this step (the same
  reaction delay, the same ramp state, services/sim/expert/human.py). What the
  step's joystick noise adds; nobody can predict it from what the robot sees.
- **oracle**: a second expert, run beside the first on the same truth with the
  same seeds but no hand noise at all: it knows the expert's goal pose, plan,
  hysteresis and reaction delay. What is left is what the noise did to the
  trajectory, which no policy that does not see the noise can follow.
- **seen**: the same noiseless expert, shown only the people the tracks show, at
  their true positions and velocities: what the people out of the tracks' view
  (behind the robot, hidden, missed) cost it, without the tracks' own errors.
- **tracks**: the same noiseless expert, fed the recorded tracks instead of the
  truth (people where the tracker put them, with the tracker's velocities; the
  unseen absent; false tracks as bystanders). The room, the furniture and who
  belongs to which group it still knows (from a matching of tracks to truth within
  1 m), as a pilot looking at the camera would. What perception costs the
  expert's own rule: a policy that sees tracks only is at least that far from
  the labels unless it can guess what the tracks miss.

Both shadow experts drive nothing: they run open loop along the recorded
trajectory (the robot's true pose each step), so the labels and the inputs are
exactly those of the dataset. Per-episode sums are written, so that each Table I
row can state the floor on its own test episodes.

```sh
telesocial floor --data data/tracker/group.mcap --out results/table1/diagnosis/floor-group.json
```
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from schemas.messages import Tracks

REFERENCES: tuple[str, ...] = ("noise", "oracle", "seen", "tracks")
#: A track within this distance (m) of a truth person is that person (for group roles).
MATCH_GATE = 1.0


@dataclass
class EpisodeErrors:
    """Sums of squared errors of each reference against the recorded (v, ω)."""

    steps: int = 0
    sse: dict[str, list[float]] = field(default_factory=lambda: {r: [0.0, 0.0] for r in REFERENCES})

    def add(self, label: tuple[float, float], refs: dict[str, tuple[float, float]]) -> None:
        self.steps += 1
        for name, (v, w) in refs.items():
            self.sse[name][0] += (v - label[0]) ** 2
            self.sse[name][1] += (w - label[1]) ** 2

    def as_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "sse": {k: list(v) for k, v in self.sse.items()}}


def state_from_tracks(truth_state: Any, tracks: Tracks, *, true_values: bool = False) -> Any:
    """The world as the tracks show it: the true robot, room and groups; people where
    the tracks are, each matched to the truth person within MATCH_GATE for its role,
    group and facing (Hungarian on distance), unmatched tracks as bystanders.
    `true_values`: the matched people at their true positions and velocities, and no
    false tracks (who is seen, not where)."""
    from scipy.optimize import linear_sum_assignment

    from services.sim.state import Group, Person, WorldState

    robot = truth_state.robot
    c, s = math.cos(robot.theta), math.sin(robot.theta)
    seen = []
    for t in tracks.tracks:
        x = robot.x + c * t.x - s * t.y
        y = robot.y + s * t.x + c * t.y
        vx, vy = c * t.vx - s * t.vy, s * t.vx + c * t.vy
        seen.append((x, y, vx, vy))
    people_truth = truth_state.people
    match: dict[int, int] = {}
    if seen and people_truth:
        dist = np.array(
            [[math.hypot(x - p.x, y - p.y) for p in people_truth] for x, y, _, _ in seen]
        )
        # Pairs beyond the gate cost more than any gated set of pairs, so that the
        # assignment never trades a close pair for two far ones.
        cost = np.where(dist < MATCH_GATE, dist, 1e6)
        rows, cols = linear_sum_assignment(cost)
        match = {int(r): int(k) for r, k in zip(rows, cols, strict=True) if dist[r, k] < MATCH_GATE}
    people: list[Any] = []
    for i, (x, y, vx, vy) in enumerate(seen):
        if i in match:
            p = people_truth[match[i]]
            people.append(p if true_values else replace(p, x=x, y=y, vx=vx, vy=vy))
        elif not true_values:
            heading = math.atan2(vy, vx) if math.hypot(vx, vy) > 0.1 else 0.0
            tid = 100_000 + tracks.tracks[i].id
            people.append(Person(id=tid, x=x, y=y, vx=vx, vy=vy, theta=heading, role="bystander"))
    visible = {p.id for p in people}
    groups = [
        Group(g.id, g.cx, g.cy, g.radius, g.formation, [m for m in g.members if m in visible])
        for g in truth_state.groups
    ]
    return WorldState(
        t=truth_state.t,
        robot=replace(robot),
        people=people,
        groups=groups,
        clutter=truth_state.clutter,
        width=truth_state.width,
        depth=truth_state.depth,
        target_id=truth_state.target_id,
        task=truth_state.task,
        episode=truth_state.episode,
        collision=truth_state.collision,
        collisions=truth_state.collisions,
        start=truth_state.start,
        variant=truth_state.variant,
    )


def measure(path: Path, *, steps: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Re-run the collection of `path` and score the three references per episode."""
    from evaluation.lockstep import LockstepRunner, make_perception
    from schemas.mcap_io import read_by_topic
    from services.policy.dataset import file_metadata
    from services.sim.expert.pilot import ExpertPilot
    from services.sim.stepper import SimConfig, pilot_for_base, stream_seed
    from telesocial.config import from_dict

    meta = file_metadata(path)
    for key in ("task", "seed", "steps", "perception", "sim_config"):
        if key not in meta:
            raise ValueError(
                f"{path}: no {key!r} in its metadata (not a `telesocial collect` file)"
            )
    task, seed = meta["task"], int(meta["seed"])
    total = int(meta["steps"]) if steps is None else min(steps, int(meta["steps"]))
    config = from_dict(SimConfig, json.loads(meta["sim_config"]))
    recorded = [
        (r.message.v, r.message.omega)
        for r in read_by_topic(path, ["pilot/cmd_vel"])["pilot/cmd_vel"]
    ]
    runner = LockstepRunner(
        task, seed=seed, config=config, perception=make_perception(meta["perception"])
    )
    quiet = replace(pilot_for_base(config), noise_v=0.0, noise_omega=0.0)
    shadows = {
        "oracle": ExpertPilot(task, quiet, seed=0),
        "seen": ExpertPilot(task, quiet, seed=0),
        "tracks": ExpertPilot(task, quiet, seed=0),
    }
    episodes: dict[int, EpisodeErrors] = {}
    mismatched = 0
    started = time.perf_counter()

    def reset_shadows() -> None:
        state = runner.sim.world.state
        for shadow in shadows.values():
            shadow.reset(state, seed=stream_seed(seed, runner.sim.episode, "pilot"))

    runner.start_episode()
    reset_shadows()
    step = 0
    while step < total:
        truth_state = runner.sim.world.state
        # The shadows see this step's state before the sim's pilot acts on it.
        oracle = shadows["oracle"].act(truth_state)
        sensed = runner.sense()
        label = (sensed.pilot.v, sensed.pilot.omega)
        if step < len(recorded) and not np.allclose(label, recorded[step], atol=1e-9):
            mismatched += 1
        tracked = shadows["tracks"].act(state_from_tracks(truth_state, sensed.tracks))
        only_seen = shadows["seen"].act(
            state_from_tracks(truth_state, sensed.tracks, true_values=True)
        )
        refs = {
            "noise": runner.sim.pilot.hand.clean,
            "oracle": (oracle.v, oracle.omega),
            "seen": (only_seen.v, only_seen.omega),
            "tracks": (tracked.v, tracked.omega),
        }
        episodes.setdefault(runner.sim.episode, EpisodeErrors()).add(label, refs)
        runner.actuate(sensed, sensed.pilot)
        step += 1
        if progress and step % 2000 == 0:
            rate = step / (time.perf_counter() - started)
            print(f"floor {task}: {step}/{total} steps, {rate:.0f} steps/s", file=sys.stderr)
        if step >= total:
            break
        if runner.sim.done:
            runner.end_episode(truncated=False)
            runner.sim.new_episode()
            runner.start_episode()
            reset_shadows()
    if mismatched:
        raise ValueError(
            f"{path}: the re-run's pilot differs from the recording at {mismatched} of {step} "
            "steps (another code revision or config): its floor would not be this data's"
        )
    return {
        "file": path.name,
        "task": task,
        "seed": seed,
        "steps": step,
        "recorded_steps": len(recorded),
        "episodes": {str(k): v.as_dict() for k, v in episodes.items()},
        "seconds": round(time.perf_counter() - started, 1),
    }


def floor_over(result: dict[str, Any], keys: list[str] | None = None) -> dict[str, float]:
    """MSE (mean over steps and both outputs) of each reference, over the episodes
    whose dataset keys (`<file>#<episode>`) are `keys` (all when None)."""
    name = result["file"]
    chosen = [v for k, v in result["episodes"].items() if keys is None or f"{name}#{k}" in keys]
    n = sum(e["steps"] for e in chosen)
    if n == 0:
        return {r: math.nan for r in REFERENCES}
    return {r: sum(sum(e["sse"][r]) for e in chosen) / (2 * n) for r in REFERENCES}


def floor_main(ns: argparse.Namespace) -> int:
    from telesocial.provenance import made

    # The revision that runs is the one at the start (a tree may move during the run).
    record = made(getattr(ns, "command_line", "") or f"telesocial floor --data {ns.data}")
    try:
        result = measure(ns.data, steps=ns.steps, progress=not ns.quiet)
    except (OSError, ValueError) as exc:
        print(f"telesocial floor: {exc}", file=sys.stderr)
        return 2
    overall = floor_over(result)
    report = {**record, **result, "mse": overall}
    ns.out.parent.mkdir(parents=True, exist_ok=True)
    ns.out.write_text(json.dumps(report, indent=1) + "\n")
    print(
        f"floor {result['task']}: {result['steps']} steps, {len(result['episodes'])} episodes; "
        + ", ".join(f"{r} {overall[r]:.5f}" for r in REFERENCES)
        + f" (MSE against the recorded commands); {result['seconds']:.0f} s; wrote {ns.out}"
    )
    return 0


def add_floor_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, required=True, help="a `telesocial collect` .mcap")
    parser.add_argument("--out", type=Path, required=True, help="JSON report to write")
    parser.add_argument("--steps", type=int, default=None, help="only the first N steps")
    parser.add_argument("--quiet", action="store_true")
