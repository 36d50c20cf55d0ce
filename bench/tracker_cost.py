"""Tracker cost per frame on one core: the Kalman tracker and the naive baseline, side by side.

A synthetic crowd of N people walks (constant speed 0.3-1.2 m/s, headings
drifting, bouncing off the edge) in a disc around the robot, as dense as a
room with a group in it (`--area` m² per person), and the simulator's own
laser and RGB-D models (services/sim/sensors.py, default noise, misses, false
positives and occlusion; the laser's range stretched to the disc so that
everyone can be seen) make the sensor frames. The robot turns slowly on the
spot, so the odom-frame bookkeeping is exercised. Frames are made first; only
`step()` (predict, both sensors' updates, management, target, output
Tracks) is timed, after a warm-up that lets the tracks confirm.

Reported per N: the mean cost per frame as CPU time of the timing thread
(`time.thread_time`: what one core spends on it, whatever else the machine is
running) and as wall time, each the best of `--repeats` passes over the same
frames (the usual way to time on a shared machine); the 99th percentile of the
wall time in that pass; the detections per frame and the tracks published.
The issue's bound, checked on the CPU time: <= 1 ms at 20 people, <= 10 ms at 100.
The default density, 5 m² a person, is the scenarios' 10 x 10 m room holding 20.

Run: .venv/bin/python bench/tracker_cost.py [--people 5,10,20,50,100] [--frames 400]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections.abc import Callable

import numpy as np

from schemas.messages import Detections, Header, TargetSelection
from services.perception.common import PeopleTracker, Pose2D
from services.perception.naive import NaiveTracker
from services.perception.tracker import Tracker
from services.sim.appearance import AppearanceModel
from services.sim.sensors import LaserConfig, LaserDetector, RgbdDetector
from services.sim.state import Person, RobotState, WorldState

DT = 0.1
#: The issue's bounds (ms per frame) by number of people.
BOUNDS = {20: 1.0, 100: 10.0}


def make_frames(
    people: int, frames: int, seed: int, area: float
) -> list[tuple[float, Pose2D, list[Detections]]]:
    """The sensor frames of a crowd of `people` walking around a slowly turning robot."""
    rng = np.random.default_rng(seed)
    radius = max(math.sqrt(people * area / math.pi), 2.0)
    room = 2 * radius + 4.0
    centre = room / 2
    r = radius * np.sqrt(rng.random(people))
    a = rng.uniform(-math.pi, math.pi, people)
    pos = np.stack([centre + r * np.cos(a), centre + r * np.sin(a)], axis=1)
    heading = rng.uniform(-math.pi, math.pi, people)
    speed = rng.uniform(0.3, 1.2, people)
    laser = LaserDetector(LaserConfig(range_max=radius + 1.0), seed=seed)
    rgbd = RgbdDetector(seed=seed + 1)
    looks = AppearanceModel(seed=seed + 2)  # camera detections carry descriptors, as live
    out = []
    theta = 0.0
    for k in range(frames):
        state = WorldState(
            t=k * DT,
            robot=RobotState(x=centre, y=centre, theta=theta),
            people=[Person(id=i, x=float(x), y=float(y)) for i, (x, y) in enumerate(pos.tolist())],
            width=room,
            depth=room,
        )
        stamp = k * DT
        if k == 0:
            looks.reset(state)
        camera = rgbd.detect(state, appearance=looks)
        scans = [
            Detections(header=Header(stamp=stamp), sensor="laser", detections=laser.detect(state)),
            Detections(header=Header(stamp=stamp), sensor="rgbd", detections=camera),
        ]
        # The odom frame is the world here: odometry is not under test.
        out.append((stamp, Pose2D(centre, centre, theta), scans))
        heading += rng.normal(0.0, 0.15, people)
        step = np.stack([np.cos(heading), np.sin(heading)], axis=1) * (speed * DT)[:, None]
        pos = pos + step
        outside = np.hypot(pos[:, 0] - centre, pos[:, 1] - centre) > radius
        heading[outside] += math.pi  # turn back in
        pos[outside] -= step[outside]
        theta = (theta + 0.2 * DT + math.pi) % (2 * math.pi) - math.pi
    return out


def time_tracker(
    make: Callable[[], PeopleTracker],
    frames: list[tuple[float, Pose2D, list[Detections]]],
    warmup: int,
    repeats: int,
) -> dict[str, float]:
    best: list[float] | None = None
    best_cpu = math.inf
    shown = 0.0
    for _ in range(repeats):
        tracker = make()
        # The pilot picks someone, as in every episode: the target logic is timed too.
        first = frames[0][2][0].detections
        selection = None
        if first:
            selection = TargetSelection(header=Header(stamp=0.0), x=first[0].x, y=first[0].y)
        costs = []
        cpu = 0.0
        published = 0
        for k, (stamp, pose, scans) in enumerate(frames):
            started, started_cpu = time.perf_counter(), time.thread_time()
            tracks = tracker.step(stamp, pose, scans, selection if k == 0 else None)
            elapsed, elapsed_cpu = time.perf_counter() - started, time.thread_time() - started_cpu
            if k >= warmup:
                costs.append(elapsed)
                cpu += elapsed_cpu
                published += len(tracks.tracks)
        best_cpu = min(best_cpu, cpu / len(costs))
        if best is None or sum(costs) < sum(best):
            best = costs
            shown = published / len(costs)
    assert best is not None
    ms = np.array(best) * 1e3
    return {
        "cpu_ms": best_cpu * 1e3,
        "wall_ms": float(ms.mean()),
        "p99_ms": float(np.percentile(ms, 99)),
        "tracks": shown,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--people", default="5,10,20,50,100")
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--area", type=float, default=5.0, help="m² per person")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="also print the results as JSON")
    ns = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    counts = [int(n) for n in ns.people.split(",") if n]
    results = {}
    print(f"cost per frame, ms (cpu: one core's time; wall; p99 of wall); {ns.area} m² a person")
    print(
        f"{'people':>6} {'dets':>5} | {'tracker cpu':>11} {'wall':>6} {'p99':>6} {'tracks':>6} |"
        f" {'naive cpu':>9} {'wall':>6} {'p99':>6} {'tracks':>6} | bound (cpu)"
    )
    for n in counts:
        frames = make_frames(n, ns.frames, ns.seed, ns.area)
        dets = np.mean([sum(len(s.detections) for s in f[2]) for f in frames])
        ours = time_tracker(Tracker, frames, ns.warmup, ns.repeats)
        naive = time_tracker(NaiveTracker, frames, ns.warmup, ns.repeats)
        bound = BOUNDS.get(n)
        verdict = "" if bound is None else f"<= {bound} ms: "
        if bound is not None:
            verdict += "PASS" if ours["cpu_ms"] <= bound else "FAIL"
        print(
            f"{n:>6} {dets:>5.1f} | {ours['cpu_ms']:>11.3f} {ours['wall_ms']:>6.3f}"
            f" {ours['p99_ms']:>6.2f} {ours['tracks']:>6.1f} | {naive['cpu_ms']:>9.3f}"
            f" {naive['wall_ms']:>6.3f} {naive['p99_ms']:>6.2f} {naive['tracks']:>6.1f}"
            f" | {verdict}",
            flush=True,
        )
        results[n] = {"detections": float(dets), "tracker": ours, "naive": naive}
    if len(counts) > 1:
        # Growth: cost ratio per doubling of people, from the first to the last count.
        lo, hi = counts[0], counts[-1]
        slope = math.log(results[hi]["tracker"]["cpu_ms"] / results[lo]["tracker"]["cpu_ms"])
        slope /= math.log(hi / lo)
        print(f"growth: tracker cost ~ people^{slope:.2f} from {lo} to {hi} people")
    if ns.json:
        print(json.dumps({"frames": ns.frames, "results": results}))


if __name__ == "__main__":
    main()
