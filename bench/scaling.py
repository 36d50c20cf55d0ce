"""Scaling curves: perception + policy cost against people in view, and the recorder
against message rate. Writes results/performance/ (PNG + a JSON the README's table is from).

    .venv/bin/python bench/scaling.py [--people 1,2,5,10,20,50,100] [--rates 1,10,100]

1. Per frame, on one core (CPU time of the timing thread): the Kalman tracker's
   `step` on a crowd of N people (bench/tracker_cost.py's frames: the
   simulator's laser and RGB-D models, default noise), then DBSoC's `act` on the
   tracks it made (models/dbsoc-group: painting the ternary image, three conv
   layers, two LSTM layers). The painted image is a fixed size, so the policy's
   cost should stay flat while the tracker's grows.
2. The recorder service (a real process on a loopback router) under the stack's
   own message mix (one simulated second of the group task: laser, RGB-D,
   odometry, truth, clock, tracks, commands, statuses, as `telesocial up`
   publishes them) at 1×, 10× and 100× its rate, for `--seconds` each: messages
   sent, recorded (read back from the MCAP) and dropped; the longest time the
   file went without growing while messages came (how stale the disk copy
   gets: the flush delay); the recorder's CPU, % of one core.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.pubsub_overhead import free_port  # noqa: E402
from bench.tracker_cost import make_frames  # noqa: E402

OUT = ROOT / "results" / "performance"
ROBOT = "scalebot"


# ------------------------------------------------------------------ 1. people


def people_curve(counts: list[int], frames: int, warmup: int) -> dict[int, dict[str, float]]:
    import torch

    from services.perception.tracker import Tracker
    from services.policy.catalog import load_policy, parse_spec

    torch.set_num_threads(1)
    policy = load_policy(parse_spec("dbsoc@models/dbsoc-group"), ROOT / "models", "group")
    out = {}
    for n in counts:
        data = make_frames(n, frames, seed=0, area=5.0)
        tracker = Tracker()
        policy.reset()
        cost_t, cost_p, shown = [], [], []
        for k, (stamp, pose, scans) in enumerate(data):
            t0 = time.thread_time()
            tracks = tracker.step(stamp, pose, scans, None)
            t1 = time.thread_time()
            policy.act(tracks)
            t2 = time.thread_time()
            if k >= warmup:
                cost_t.append(t1 - t0)
                cost_p.append(t2 - t1)
                shown.append(len(tracks.tracks))
        out[n] = {
            "tracker_ms": float(np.mean(cost_t) * 1e3),
            "policy_ms": float(np.mean(cost_p) * 1e3),
            "tracks": float(np.mean(shown)),
        }
        row = out[n]
        print(
            f"{n:>4} people ({row['tracks']:5.1f} tracks): tracker {row['tracker_ms']:6.3f} ms,"
            f" DBSoC {row['policy_ms']:6.3f} ms,"
            f" both {row['tracker_ms'] + row['policy_ms']:6.3f} ms",
            flush=True,
        )
    return out


# ---------------------------------------------------------------- 2. recorder


def stack_mix() -> list[tuple[str, bytes]]:
    """One simulated second of what the stack publishes, as (topic, payload)."""
    from schemas.codec import encode
    from schemas.messages import Clock, Header, Twist
    from services.perception.common import Pose2D
    from services.perception.tracker import Tracker
    from services.sim.stepper import SimStepper

    sim, tracker = SimStepper("group", seed=3), Tracker()
    mix: list[tuple[str, bytes]] = []
    for _ in range(10):
        obs = sim.observe()
        twist, selection = sim.pilot_act()
        pose = Pose2D(obs.odom.x, obs.odom.y, obs.odom.theta)
        tracks = tracker.step(obs.laser.header.stamp, pose, [obs.laser, obs.rgbd], selection)
        stamp = obs.laser.header.stamp
        mix += [
            ("clock", encode(Clock(header=Header(stamp=stamp)))),
            ("sensors/laser", encode(obs.laser)),
            ("sensors/rgbd", encode(obs.rgbd)),
            ("base/odom", encode(obs.odom)),
            ("sim/truth", encode(obs.truth)),
            ("pilot/target", encode(selection)),
            ("perception/tracks", encode(tracks)),
            ("policy/cmd_vel", encode(twist)),
        ]
        base = encode(Twist(header=Header(stamp=stamp), v=twist.v, omega=twist.omega, source="s"))
        mix += [("base/cmd_vel", base), ("base/cmd_vel", base)]  # 20 Hz
        sim.advance(twist.v, twist.omega)
    return mix


def proc_cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def recorder_at(rate: int, seconds: float, mix: list[tuple[str, bytes]], work: Path) -> dict:
    import zenoh

    from schemas.mcap_io import read_messages

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(config)
    folder = work / f"rec-{rate}x"
    env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
    env.update(TELESOCIAL_SECRETS="none", TELESOCIAL_CLOCK="wall", PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.recorder", "--dir", str(folder), "--name", "scale"]
        + ["--connect", endpoint, "--robot", ROBOT],
        cwd=ROOT,
        env=env,
        stdout=(work / f"recorder-{rate}x.log").open("w"),
        stderr=subprocess.STDOUT,
    )
    client = zenoh.Config()
    client.insert_json5("mode", '"client"')
    client.insert_json5("connect/endpoints", json.dumps([endpoint]))
    client.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(client)
    try:
        alive = f"{ROBOT}/alive/recorder/**"
        deadline = time.monotonic() + 30
        while not list(session.liveliness().get(alive, timeout=0.5)):
            if time.monotonic() > deadline:
                raise RuntimeError(f"the recorder did not start: {work}")
        pubs = {t: session.declare_publisher(f"{ROBOT}/{t}") for t in {t for t, _ in mix}}
        files = sorted(folder.glob("*.mcap"))
        cpu0, wall0 = proc_cpu_seconds(proc.pid), time.monotonic()
        sent, period = 0, 1.0 / (len(mix) * rate)
        sizes: list[tuple[float, int]] = []
        next_at = time.monotonic()
        end = next_at + seconds
        while time.monotonic() < end:
            topic, payload = mix[sent % len(mix)]
            pubs[topic].put(payload)
            sent += 1
            next_at += period
            if sent % max(1, len(mix) * rate // 50) == 0:  # ~50 looks a second at the file
                files = files or sorted(folder.glob("*.mcap"))
                if files:
                    sizes.append((time.monotonic(), files[-1].stat().st_size))
            delay = next_at - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        busy = (proc_cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - wall0)
        time.sleep(1.0)
        for pub in pubs.values():
            pub.undeclare()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
        session.close()
        router.close()
    recorded = sum(
        1
        for m in read_messages(sorted(folder.glob("*.mcap"))[-1])
        if m.topic in {t for t, _ in mix}
    )
    stale, last_growth, last_size = 0.0, None, -1
    for t, size in sizes:
        if size != last_size:
            if last_growth is not None:
                stale = max(stale, t - last_growth)
            last_growth, last_size = t, size
    return {
        "rate_x": rate,
        "msgs_per_s": len(mix) * rate,
        "sent": sent,
        "recorded": recorded,
        "lost": sent - recorded,
        "file_stale_max_s": round(stale, 3),
        "cpu_percent": round(100 * busy, 1),
    }


# --------------------------------------------------------------------- output


def plot(people: dict[int, dict[str, float]], recorder: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    n = sorted(people)
    for key, label in (("tracker_ms", "tracker"), ("policy_ms", "DBSoC act")):
        a.plot(n, [people[k][key] for k in n], marker="o", label=label)
    a.plot(n, [people[k]["tracker_ms"] + people[k]["policy_ms"] for k in n], "k--", label="both")
    a.set_xscale("log")
    a.set_xlabel("people in view")
    a.set_ylabel("ms per frame (one core, CPU time)")
    a.set_title("perception + policy cost per frame")
    a.grid(alpha=0.3)
    a.legend()
    rates = [r["msgs_per_s"] for r in recorder]
    b.plot(rates, [r["cpu_percent"] for r in recorder], marker="o", label="recorder CPU, % core")
    b.plot(
        rates, [100 * r["lost"] / max(r["sent"], 1) for r in recorder], marker="s", label="lost, %"
    )
    b.set_xscale("log")
    b.set_xlabel("messages / s (1×, 10×, 100× the stack's rate)")
    b.set_title("the recorder under load")
    b.grid(alpha=0.3)
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--people", default="1,2,5,10,20,50,100")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--rates", default="1,10,100")
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--out", type=Path, default=OUT)
    ns = parser.parse_args()
    ns.out.mkdir(parents=True, exist_ok=True)
    print("1. perception + policy per frame, one core")
    people = people_curve([int(x) for x in ns.people.split(",")], ns.frames, ns.warmup)
    print("2. the recorder at K x the stack's message rate")
    mix = stack_mix()
    recorder = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate in [int(x) for x in ns.rates.split(",")]:
            row = recorder_at(rate, ns.seconds, mix, Path(tmp))
            recorder.append(row)
            print(
                f"  {rate:>4}x ({row['msgs_per_s']:>6} msg/s): sent {row['sent']}, recorded "
                f"{row['recorded']}, lost {row['lost']},"
                f" file stale <= {row['file_stale_max_s']} s, CPU {row['cpu_percent']} % of a core",
                flush=True,
            )
    plot(people, recorder, ns.out / "scaling.png")
    from telesocial.provenance import command_line, made

    record = made(command_line(None, program=".venv/bin/python bench/scaling.py"))
    (ns.out / "scaling.json").write_text(
        json.dumps({**record, "people": people, "recorder": recorder}, indent=2) + "\n"
    )
    print(f"wrote {ns.out / 'scaling.png'} and scaling.json")


if __name__ == "__main__":
    main()
