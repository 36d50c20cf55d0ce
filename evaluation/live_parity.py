"""Live parity: the live stack against the lockstep runner, same task, seed and sim time.

The live side is `telesocial up` itself (the launcher, its embedded router and
compose.yaml's services as processes: sim with `--pilot-target-only`, the
Kalman tracker, DBSoC trained on the task, safety, recorder), on a compose
file that differs from the repo's only in the task, seed, speed, artifact and
recording folder. The lockstep side is `LockstepRunner` with the same tracker,
policy and limiter in one process. Both recordings are scored alike: tracking
(MOTA, IDF1, target accuracy, evaluation/tracking_eval.py) and behaviour
(distance to the target, time it is in the camera cone, evaluation/behaviour.py).

The live recording is also checked for one time base: every header stamp must be
within one sim tick of the newest `sim/truth` the recorder had when it logged
the message.

    python -m evaluation.live_parity --tasks group,follow --seeds 0-4 --seconds 180

The two runs do not follow the same trajectory: live, a command reaches the base
a few milliseconds to one tick later than in lockstep (timing jitter), and the
trajectories part ways after that; the scores are what must agree. One run's
target accuracy is nearly all or nothing (a wrong person taken when the target
is hidden, and kept for a minute, costs 0.2-0.3), in lockstep as live, and on
which seeds it happens depends on the path taken, so the verdict is on the mean
over seeds, with every run shown: live must not be worse than lockstep by more
than 0.05 (it may be better: a seed whose lockstep path took a wrong person
need not take one live).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
ROBOT = "parity"
#: Target accuracy may differ by this much between live and lockstep (the issue's bar).
TARGET_ACCURACY_TOLERANCE = 0.05


@dataclass
class LiveRun:
    recording: Path
    sim_seconds: float
    wall_seconds: float
    log: Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def live_compose(workdir: Path, task: str, seed: int, speed: float) -> Path:
    """The repo's compose.yaml with this run's task, seed, speed, artifact and folder."""
    import yaml

    data = yaml.safe_load((ROOT / "compose.yaml").read_text())
    services = data["services"]
    sim = services["sim"]["command"]
    sim[sim.index("--task") + 1] = task
    sim += ["--seed", str(seed), "--speed", str(speed)]
    policy = services["policy"]["command"]
    policy[policy.index("--artifact") + 1] = f"models/dbsoc-{task}"
    services["recorder"]["command"] = [
        *["python", "-m", "services.recorder", "--dir", str(workdir / "recordings")],
        *["--name", f"live-{task}-{seed}", "--rotate-size", "0", "--rotate-seconds", "0"],
    ]
    # The web console watches; it is not part of what live and lockstep compare.
    services.pop("console", None)
    data.pop("x-telesocial-service", None)
    (workdir / "models").unlink(missing_ok=True)
    (workdir / "models").symlink_to(ROOT / "models", target_is_directory=True)
    path = workdir / "compose.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def run_live(
    task: str, seed: int, seconds: float, workdir: Path, *, speed: float = 1.0, quiet: bool = False
) -> LiveRun:
    """`telesocial up` on this task until the sim has run `seconds`; its recording."""
    from telesocial.launcher import run_up
    from telesocial.node import Node
    from telesocial.zenoh_config import ZenohArgs

    workdir.mkdir(parents=True, exist_ok=True)
    for old in (workdir / "recordings").glob(f"live-{task}-{seed}-*.mcap"):
        old.unlink()  # the recorder never overwrites; this run's file takes the name
    compose = live_compose(workdir, task, seed, speed)
    listen = f"tcp/127.0.0.1:{free_port()}"
    # The stack as users run it: authenticated, with access control; this tool is the operator.
    secrets = workdir / "secrets"
    stop = threading.Event()
    log = workdir / f"up-{task}-{seed}.log"
    codes: list[int] = []
    started = time.monotonic()
    with log.open("w") as stream:
        thread = threading.Thread(
            target=lambda: codes.append(
                run_up(
                    compose,
                    router_listen=listen,
                    robot=ROBOT,
                    stream=stream,
                    stop=stop,
                    secrets_dir=secrets,
                )
            ),
            name="up",
        )
        thread.start()
        args = ZenohArgs(
            mode="client", connect=[listen], robot=ROBOT, clock="wall", secrets=secrets
        )
        sim_time, last = 0.0, 0.0
        try:
            with Node(
                "parity", args, handle_signals=False, announce=False, open_timeout=30
            ) as node:
                deadline = time.monotonic() + 60 + 4 * seconds / speed
                while sim_time < seconds:
                    if time.monotonic() > deadline or not thread.is_alive():
                        raise RuntimeError(f"the live {task} run did not get to {seconds} s: {log}")
                    replies = node.query("sim/control", {"op": "status"}, timeout=1.0)
                    if replies and replies[0].ok:
                        sim_time = float(replies[0].data.get("sim_time", 0.0))
                    if not quiet and time.monotonic() - last >= 10:
                        last = time.monotonic()
                        print(f"live {task}: {sim_time:.0f}/{seconds:.0f} s", file=sys.stderr)
                    time.sleep(0.5)
        finally:
            stop.set()
            thread.join(timeout=60)
    wall = time.monotonic() - started
    parts = sorted((workdir / "recordings").glob(f"live-{task}-{seed}-*.mcap"))
    if len(parts) != 1:
        raise RuntimeError(f"expected one recording part, found {parts}")
    return LiveRun(parts[0], sim_time, wall, log)


def run_lockstep(task: str, seed: int, seconds: float, out: Path) -> Path:
    """The same stack in lockstep: tracker, DBSoC of the task, the limiter; its MCAP."""
    from evaluation.lockstep import LockstepRunner
    from evaluation.tracking_perception import tracker_perception
    from schemas.mcap_io import McapWriter
    from services.policy.registry import load_artifact

    policy = load_artifact(ROOT / "models" / f"dbsoc-{task}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.unlink(missing_ok=True)
    with McapWriter(out, robot=ROBOT, metadata={"task": task, "perception": "tracker"}) as writer:
        runner = LockstepRunner(
            task, seed=seed, perception=tracker_perception(), policy=policy, writer=writer
        )
        runner.run(round(seconds / runner.sim.world.config.dt))
    return out


def stamp_check(path: Path, tick: float = 0.1) -> dict[str, Any]:
    """Each topic's worst offset from the sim/truth time it was logged at, and how many
    exceed one tick.

    A message's truth time is that of the `sim/truth` logged just before or just after it,
    whichever is nearer in stamp: the sim publishes the clock (and an episode's events)
    just before the truth of their tick, and at an episode boundary sim time steps by
    two ticks. Messages logged before the first sim/truth (while the clock waits for the
    stack) are held to the first one, and also counted apart.
    """
    from schemas.mcap_io import read_messages

    logged = [
        (r.topic, r.message.header.stamp)  # type: ignore[attr-defined]
        for r in read_messages(path)
    ]
    truths = [i for i, (topic, _) in enumerate(logged) if topic == "sim/truth"]
    worst: dict[str, float] = defaultdict(float)
    beyond: dict[str, int] = defaultdict(int)
    count: dict[str, int] = defaultdict(int)
    before = 0
    k = 0  # index into truths of the first truth logged after message i
    for i, (topic, stamp) in enumerate(logged):
        while k < len(truths) and truths[k] < i:
            k += 1
        if topic == "sim/truth":
            continue
        before += k == 0
        near = [logged[truths[j]][1] for j in (k - 1, k) if 0 <= j < len(truths)]
        if not near:
            continue
        off = min(abs(stamp - t) for t in near)
        count[topic] += 1
        worst[topic] = max(worst[topic], off)
        if off > tick + 1e-6:
            beyond[topic] += 1
    return {
        "tick_s": tick,
        "messages": sum(count.values()),
        "before_truth": before,
        "beyond_one_tick": sum(beyond.values()),
        "by_topic": {
            topic: {"messages": count[topic], "worst_s": round(worst[topic], 6)}
            | ({"beyond_one_tick": beyond[topic]} if beyond[topic] else {})
            for topic in sorted(count)
        },
    }


def scores(path: Path) -> dict[str, Any]:
    """Tracking and behaviour of one recording."""
    from evaluation.behaviour import behaviour
    from evaluation.tracking_eval import evaluate, load_recording

    recording = load_recording(path)
    tracking = evaluate(recording, ["recorded"])[0].metrics
    truths = [t.truth for t in recording.ticks if t.truth is not None]
    counts: dict[str, int] = defaultdict(int)
    with_truth = [tick for tick in recording.ticks if tick.truth is not None]
    # The last truth frame's tracks can be in flight when the stack stops (perception
    # answers within the tick, the recorder closes at once): it is counted apart, so
    # a frame missing anywhere before it still shows.
    for tick in with_truth[:-1]:
        counts["truth"] += 1
        counts["tracks"] += tick.tracks is not None
    if with_truth:
        counts["last_frame_tracks"] = int(with_truth[-1].tracks is not None)
    return {
        "tracking": {k: tracking[k] for k in ("MOTA", "IDF1", "ID_switches", "target_accuracy")},
        "behaviour": behaviour(truths),
        "frames": dict(counts),
        "rejected": recording.rejected,
    }


def compare_task(
    task: str, seed: int, seconds: float, workdir: Path, *, speed: float = 1.0, quiet: bool = False
) -> dict[str, Any]:
    live = run_live(task, seed, seconds, workdir / "live", speed=speed, quiet=quiet)
    lockstep = run_lockstep(task, seed, live.sim_seconds, workdir / f"lockstep-{task}-{seed}.mcap")
    ours, theirs = scores(live.recording), scores(lockstep)
    diff = abs(ours["tracking"]["target_accuracy"] - theirs["tracking"]["target_accuracy"])
    return {
        "task": task,
        "seed": seed,
        "speed": speed,
        "sim_seconds": round(live.sim_seconds, 1),
        "live_wall_seconds": round(live.wall_seconds, 1),
        "live": ours,
        "lockstep": theirs,
        "target_accuracy_difference": round(diff, 4),
        "stamps": stamp_check(live.recording),
        "live_recording": str(live.recording),
        "lockstep_recording": str(lockstep),
    }


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def summary(results: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per task: mean target accuracy live and lockstep over the seeds, and the verdict."""
    out: dict[str, dict[str, Any]] = {}
    for task in dict.fromkeys(r["task"] for r in results):
        runs = [r for r in results if r["task"] == task]
        live = [r["live"]["tracking"]["target_accuracy"] for r in runs]
        lock = [r["lockstep"]["tracking"]["target_accuracy"] for r in runs]
        difference = sum(live) / len(live) - sum(lock) / len(lock)
        out[task] = {
            "seeds": [r["seed"] for r in runs],
            "live_mean": round(sum(live) / len(live), 4),
            "lockstep_mean": round(sum(lock) / len(lock), 4),
            "live_runs_at_least_0.95": sum(a >= 0.95 for a in live),
            "lockstep_runs_at_least_0.95": sum(a >= 0.95 for a in lock),
            "mean_difference": round(difference, 4),
            # One-sided: what lockstep measures must hold live, not be matched to the digit.
            "within_tolerance": difference >= -TARGET_ACCURACY_TOLERANCE,
            "stamps_beyond_one_tick": sum(r["stamps"]["beyond_one_tick"] for r in runs),
            "truth_frames_without_tracks": sum(
                r["live"]["frames"].get("truth", 0) - r["live"]["frames"].get("tracks", 0)
                for r in runs
            ),
        }
    return out


def markdown(results: list[dict[str, Any]], record: dict[str, str]) -> str:
    from telesocial.provenance import markdown_block

    lines = [
        "# Live parity: the live stack against the lockstep runner",
        "",
        markdown_block(record),
        "Made by evaluation/live_parity.py, on this repository's 2-core machine.",
        "Live: `telesocial up`'s services and router, DBSoC of the task, the Kalman tracker;",
        "lockstep: the same libraries in one process, same task, seed and sim time.",
        "",
        "| task | seeds | target acc. live (mean) | lockstep (mean) | live - lockstep | "
        "runs >= 0.95 live | lockstep | stamps beyond one tick | truth frames without tracks |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for task, s in summary(results).items():
        lines.append(
            f"| {task} | {','.join(map(str, s['seeds']))} | {s['live_mean']:.3f} | "
            f"{s['lockstep_mean']:.3f} | {s['mean_difference']:+.3f} | "
            f"{s['live_runs_at_least_0.95']}/{len(s['seeds'])} | "
            f"{s['lockstep_runs_at_least_0.95']}/{len(s['seeds'])} | "
            f"{s['stamps_beyond_one_tick']} | {s['truth_frames_without_tracks']} |"
        )
    lines += [
        "",
        "Every run:",
        "",
        "| task | seed | run | MOTA | IDF1 | ID sw. | target acc. | target dist. m (mean) | "
        "in camera | goal dist. m (mean) | tracks / truth frames |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        for run in ("live", "lockstep"):
            s = r[run]
            t, b = s["tracking"], s["behaviour"]
            lines.append(
                f"| {r['task']} | {r['seed']} | {run} | {_fmt(t['MOTA'])} | {_fmt(t['IDF1'])} | "
                f"{t['ID_switches']} | {_fmt(t['target_accuracy'])} | "
                f"{_fmt(b['target_distance_m']['mean'], 2)} | {_fmt(b['in_camera_fraction'])} | "
                f"{_fmt(b['goal_distance_m']['mean'], 2)} | "
                f"{s['frames'].get('tracks', 0)} / {s['frames'].get('truth', 0)} |"
            )
    lines += [
        "",
        "| task | seed | sim s | live wall s | stamps checked | beyond one tick | worst offset s |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        st = r["stamps"]
        worst = max((v["worst_s"] for v in st["by_topic"].values()), default=0.0)
        lines.append(
            f"| {r['task']} | {r['seed']} | {r['sim_seconds']} | {r['live_wall_seconds']} | "
            f"{st['messages']} | {st['beyond_one_tick']} | {worst:.3f} |"
        )
    lines += [
        "",
        "What differs between the two, and why (none of it is a lost message: the last",
        "column of the first table counts truth frames without tracks):",
        "",
        "- The trajectories. Live, the sim moves the world over each tick under the command",
        "  that answered the previous frame, as the lockstep runner does, but that command",
        "  came through safety's 20 Hz grid of sim time: it is ramped over the part of the",
        "  tick since it arrived, not over the whole tick, and one that reaches the sim after",
        "  its next tick (a stack slower than a tick) acts a tick late. Small differences",
        "  grow: the robot and the people it pushes around take other paths, so IDF1, ID",
        "  switches and the distances differ run to run; the scores agree, the paths do not.",
        "- Episode starts. The lockstep runner resets the policy (its LSTM state) and the",
        "  limiter at every episode; live, the policy service runs on across episodes and",
        "  the tracker restarts when the odometry jumps (a new episode's odom frame).",
        "- Start-up. The live sim's clock waits for perception, policy, safety and the",
        "  recorder (`--wait-for`), so both runs start at t = 0 with every part serving;",
        "  without the wait the first 2-3 s of a live run had no tracks.",
    ]
    return "\n".join(lines) + "\n"


def seeds_of(text: str) -> list[int]:
    """'0-4' or '0,2,5' as a list of seeds."""
    out: list[int] = []
    for part in text.split(","):
        first, _, last = part.strip().partition("-")
        out += list(range(int(first), int(last or first) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.live_parity", description=__doc__)
    parser.add_argument("--tasks", default="group,follow")
    parser.add_argument("--seeds", default="0", help="e.g. 0-4 or 0,3 (default 0)")
    parser.add_argument("--seconds", type=float, default=180.0, help="sim seconds per run")
    parser.add_argument("--speed", type=float, default=1.0, help="the live sim's --speed")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "live_parity")
    parser.add_argument("--work", type=Path, default=None, help="recordings (default: --out/work)")
    parser.add_argument("--quiet", action="store_true")
    ns = parser.parse_args(argv)
    tasks = [t.strip() for t in ns.tasks.split(",") if t.strip()]
    seeds = seeds_of(ns.seeds)
    work = ns.work or ns.out / "work"
    results = []
    for task in tasks:
        for seed in seeds:
            result = compare_task(task, seed, ns.seconds, work, speed=ns.speed, quiet=ns.quiet)
            results.append(result)
            live, lock = result["live"]["tracking"], result["lockstep"]["tracking"]
            print(
                f"live parity {task} seed {seed}: target accuracy live "
                f"{live['target_accuracy']:.3f}, lockstep {lock['target_accuracy']:.3f}; "
                f"stamps beyond one tick: {result['stamps']['beyond_one_tick']} of "
                f"{result['stamps']['messages']}",
                flush=True,
            )
    command = "python -m evaluation.live_parity " + " ".join(
        [f"--tasks {','.join(tasks)}", f"--seeds {ns.seeds}", f"--seconds {ns.seconds:g}"]
        + ([f"--speed {ns.speed:g}"] if ns.speed != 1.0 else [])
    )
    from telesocial.provenance import made

    verdict = summary(results)
    record = made(command)
    ns.out.mkdir(parents=True, exist_ok=True)
    (ns.out / "parity.json").write_text(
        json.dumps({**record, "summary": verdict, "results": results}, indent=2) + "\n"
    )
    (ns.out / "README.md").write_text(markdown(results, record))
    ok = all(
        v["within_tolerance"]
        and not v["stamps_beyond_one_tick"]
        and not v["truth_frames_without_tracks"]
        for v in verdict.values()
    )
    for task, v in verdict.items():
        print(
            f"live parity {task}: mean target accuracy live {v['live_mean']:.3f}, "
            f"lockstep {v['lockstep_mean']:.3f} over seeds {ns.seeds}"
        )
    print(f"live parity: {'PASS' if ok else 'FAIL'}; {ns.out / 'README.md'}")
    return 0 if ok else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
