"""From a sensor frame to the base command that acted on it, across the real processes.

    .venv/bin/python bench/control_path.py [--frames 300] [--rounds 2]

The perception, policy (DBSoC, models/dbsoc-group) and safety services run as
processes on a loopback router; this script plays recorded frames of the
group task (laser, RGB-D, odometry and the pilot's target, from the simulator
beforehand) at 10 Hz and listens. Each frame carries a unique stamp; the
tracks carry the frame's stamp, the policy's command the tracks', and the
base command the stamp of the command it passes on (`Twist.acts_on`), so
every base command is traced to its frame. Reported, p50/p99 in ms:
sensors → tracks, tracks → policy/cmd_vel, policy/cmd_vel → base/cmd_vel, and
the whole chain.

Beside it, in the same run (alternating rounds): the floor, the same services'
code (`start(node, ns)`) on raw zenoh-python relays (bench/raw_node.py): the
same computation with none of the Node's plumbing; and ours with safety on its
20 Hz timer alone (`tick_on_command: false`, how it was before), to show what
that wait cost. The ratios of ours against the floor are printed.

This script's own publishers use zenoh's defaults (DROP, 2-batch tx queues,
1 ms before a drop): on a busy machine the third and fourth of a frame's four
back-to-back puts, the scans, are sometimes dropped before the router, and a
frame missing a scan goes out after perception's `frame_wait` (50 ms), or not
at all. That hits every kind alike, by chance, and sets the p99 when it
happens; so each round also counts the frames that lost a scan before the
stack (seen from a client session of its own), and a last row gives the whole
chain over the frames whose scans all arrived.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.pubsub_overhead import free_port  # noqa: E402
from schemas.codec import decode, encode  # noqa: E402
from schemas.messages import Detections, Odometry, TargetSelection, Tracks, Twist  # noqa: E402

ROBOT = "pathbot"
SERVICES = {
    "perception": [],
    "policy": ["--policy", "dbsoc", "--artifact", "models/dbsoc-group", "--model-dir", "models"],
    "safety": [],
}
KINDS = ("ours", "floor", "timer only")
QS = ("p50", "p99")
HOPS = ("sensors → tracks", "tracks → policy", "policy → base", "whole chain")


def make_frames(
    n: int, seed: int = 7
) -> list[tuple[Detections, Detections, Odometry, TargetSelection]]:
    """`n` ticks of the group task, the expert driving (what a robot's sensors would send)."""
    from services.sim.stepper import SimStepper

    sim = SimStepper("group", seed=seed)
    frames = []
    for _ in range(n):
        obs = sim.observe()
        twist, selection = sim.pilot_act()
        frames.append((obs.laser, obs.rgbd, obs.odom, selection))
        sim.advance(twist.v, twist.omega)
    return frames


def open_session(endpoint: str, mode: str = "client", listen: bool = False) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    key = "listen/endpoints" if listen else "connect/endpoints"
    config.insert_json5(key, json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def start_stack(kind: str, endpoint: str, log_dir: Path) -> list[subprocess.Popen[bytes]]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
    env.update(TELESOCIAL_SECRETS="none", TELESOCIAL_CLOCK="wall", PYTHONPATH=str(ROOT))
    timer_only = log_dir / "timer-only.json"
    timer_only.write_text('{"tick_on_command": false}')
    procs = []
    for name, extra in SERVICES.items():
        if kind == "floor":
            argv = [sys.executable, str(ROOT / "bench/raw_node.py"), name, "--connect", endpoint]
        else:
            argv = [sys.executable, "-m", f"services.{name}", "--connect", endpoint]
        if kind == "timer only" and name == "safety":
            extra = ["--safety-config", str(timer_only)]
        argv += ["--robot", ROBOT, *extra]
        log = (log_dir / f"{kind.replace(' ', '-')}-{name}.log").open("w")
        procs.append(
            subprocess.Popen(argv, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        )
    return procs


def stop_stack(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Listener:
    """First arrival time of each stamp at each hop."""

    def __init__(self, session: zenoh.Session) -> None:
        self.tracks: dict[float, float] = {}
        self.policy: dict[float, float] = {}
        self.base: dict[float, float] = {}
        self._subs = [
            session.declare_subscriber(f"{ROBOT}/perception/tracks", self._on_tracks),
            session.declare_subscriber(f"{ROBOT}/policy/cmd_vel", self._on_policy),
            session.declare_subscriber(f"{ROBOT}/base/cmd_vel", self._on_base),
        ]

    def _on_tracks(self, s: zenoh.Sample) -> None:
        self.tracks.setdefault(decode(s.payload.to_bytes(), Tracks).header.stamp, time.time())

    def _on_policy(self, s: zenoh.Sample) -> None:
        self.policy.setdefault(decode(s.payload.to_bytes(), Twist).header.stamp, time.time())

    def _on_base(self, s: zenoh.Sample) -> None:
        acts_on = decode(s.payload.to_bytes(), Twist).acts_on
        if acts_on is not None:
            self.base.setdefault(acts_on, time.time())

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


class Delivered:
    """The scans that reached the router, seen from a client session of its own (a link
    like the services'): a frame missing one here was lost before the stack had it,
    in this script's own publisher (zenoh's DROP, 2-batch tx queues by default), and
    waits for perception's `frame_wait` whichever stack runs."""

    def __init__(self, endpoint: str) -> None:
        self.scans: set[tuple[str, float]] = set()
        self._session = open_session(endpoint)
        self._subs = [
            self._session.declare_subscriber(f"{ROBOT}/sensors/{name}", self._on_scan)
            for name in ("laser", "rgbd")
        ]

    def _on_scan(self, s: zenoh.Sample) -> None:
        scan = decode(s.payload.to_bytes(), Detections)
        self.scans.add((scan.sensor, scan.header.stamp))

    def complete(self, stamp: float) -> bool:
        return ("laser", stamp) in self.scans and ("rgbd", stamp) in self.scans

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._session.close()


def play(session: zenoh.Session, frames: list, listener: Listener) -> dict[float, float]:
    """Publish the frames at 10 Hz, each with a fresh stamp; stamp -> send time."""
    sent: dict[float, float] = {}
    pubs = {
        k: session.declare_publisher(f"{ROBOT}/{k}", express=True)
        for k in ("base/odom", "pilot/target", "sensors/laser", "sensors/rgbd")
    }
    chosen: dict[float, float] = {}  # the pilot's choice, from sim time to this run's stamps
    period, next_at = 0.1, time.monotonic()
    for laser, rgbd, odom, selection in frames:
        stamp = round(time.time(), 6)
        if selection.chosen_at is not None:
            chosen.setdefault(selection.chosen_at, stamp)
        out = {
            "base/odom": odom,
            "pilot/target": selection,
            "sensors/laser": laser,
            "sensors/rgbd": rgbd,
        }
        for message in out.values():
            message.header.stamp = stamp
        sim_chosen = selection.chosen_at
        if sim_chosen is not None:
            selection.chosen_at = chosen[sim_chosen]
        sent[stamp] = time.time()
        for key, message in out.items():
            pubs[key].put(encode(message))
        if sim_chosen is not None:
            selection.chosen_at = sim_chosen  # the frames are played again next round
        next_at += period
        time.sleep(max(0.0, next_at - time.monotonic()))
    time.sleep(0.5)
    for pub in pubs.values():
        pub.undeclare()
    return sent


def hops(
    sent: dict[float, float], heard: Listener, only: set[float] | None = None
) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {h: [] for h in HOPS}
    for stamp, t0 in sent.items():
        if only is not None and stamp not in only:
            continue
        t1, t2, t3 = heard.tracks.get(stamp), heard.policy.get(stamp), heard.base.get(stamp)
        if t1 is None or t2 is None or t3 is None:
            continue
        for name, value in zip(HOPS, (t1 - t0, t2 - t1, t3 - t2, t3 - t0), strict=True):
            out[name].append(value * 1e3)
    return out


def wait_ready(session: zenoh.Session, frames: list, kind: str, log_dir: Path) -> None:
    """Until a frame goes all the way to the base (every service is up and wired)."""
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        heard = Listener(session)
        sent = play(session, frames[:5], heard)
        heard.close()
        if any(hops(sent, heard)["whole chain"]):
            return
    raise RuntimeError(f"the {kind} stack never answered; logs in {log_dir}")


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=2)
    ns = parser.parse_args()
    log_dir = Path(os.environ.get("TMPDIR", "/tmp")) / "control_path"
    log_dir.mkdir(exist_ok=True)
    print(f"making {ns.frames} frames of the group task ...", file=sys.stderr)
    frames = make_frames(ns.frames)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(endpoint, mode="router", listen=True)
    session = open_session(endpoint)
    results: dict[str, dict[str, list[float]]] = {k: {h: [] for h in HOPS} for k in KINDS}
    heard_of: dict[str, list[int]] = {k: [] for k in KINDS}
    #: The whole chain over the frames whose scans all reached the router, and how
    #: many frames lost a scan before it (the `Delivered` docstring says why).
    whole_delivered: dict[str, list[float]] = {k: [] for k in KINDS}
    lost_before: dict[str, list[int]] = {k: [] for k in KINDS}
    try:
        for r in range(ns.rounds):
            for kind in KINDS if r % 2 == 0 else tuple(reversed(KINDS)):
                procs = start_stack(kind, endpoint, log_dir)
                try:
                    wait_ready(session, frames, kind, log_dir)
                    heard = Listener(session)
                    delivered = Delivered(endpoint)
                    sent = play(session, frames, heard)
                    heard.close()
                    delivered.close()
                finally:
                    stop_stack(procs)
                got = hops(sent, heard)
                heard_of[kind].append(len(got["whole chain"]))
                for h in HOPS:
                    results[kind][h] += got[h]
                complete = {stamp for stamp in sent if delivered.complete(stamp)}
                lost_before[kind].append(len(sent) - len(complete))
                whole_delivered[kind] += hops(sent, heard, complete)["whole chain"]
                print(
                    f"round {r + 1} {kind}: {len(got['whole chain'])}/{len(sent)} frames traced, "
                    f"{len(sent) - len(complete)} lost a scan before the stack",
                    file=sys.stderr,
                )
    finally:
        session.close()
        router.close()

    print(f"{'ms, p50 / p99':<18}" + "".join(f"{k:>18}" for k in KINDS) + "   ours / floor")
    summary = {}
    for h in HOPS:
        row = {k: (pct(results[k][h], 0.5), pct(results[k][h], 0.99)) for k in KINDS}
        summary[h] = {
            f"{k} {q}": v for k, pair in row.items() for q, v in zip(QS, pair, strict=True)
        }
        cells = "".join(f"{row[k][0]:>9.2f} /{row[k][1]:>7.2f}" for k in KINDS)
        ours, floor = row["ours"], row["floor"]
        print(f"{h:<18}{cells}  {ours[0] / floor[0]:>6.2f} /{ours[1] / floor[1]:>6.2f}")
    row = {k: (pct(whole_delivered[k], 0.5), pct(whole_delivered[k], 0.99)) for k in KINDS}
    cells = "".join(f"{row[k][0]:>9.2f} /{row[k][1]:>7.2f}" for k in KINDS)
    ours, floor = row["ours"], row["floor"]
    print(f"{'  every scan in':<18}{cells}  {ours[0] / floor[0]:>6.2f} /{ours[1] / floor[1]:>6.2f}")
    print(
        "frames that lost a scan before the stack, per round: "
        + ", ".join(f"{k} {lost_before[k]}" for k in KINDS)
    )
    summary["whole chain, every scan delivered"] = {
        f"{k} {q}": v for k, pair in row.items() for q, v in zip(QS, pair, strict=True)
    }
    print(
        json.dumps(
            {
                "frames": ns.frames,
                "rounds": ns.rounds,
                "traced": heard_of,
                "lost_before_the_stack": lost_before,
                **summary,
            }
        )
    )


if __name__ == "__main__":
    main()
