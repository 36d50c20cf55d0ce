"""Node substitution for real: a recorded run's sensors, replayed into the live tracker.

A lockstep collection with the Kalman tracker in the loop records the sensors,
the odometry, the pilot's target choice and the tracks that tracker made of
them. `telesocial up --only perception` (authenticated, access control on)
runs the perception service; `telesocial replay` plays `sensors/*`,
`base/odom` and, told to (`--commands`: the pilot's target is a command),
`pilot/target` back into it as the `sim` user (the robot side, whose role
puts the target; no sim runs on this prefix, so nothing mixes).
Same tracker, same input, same time base (the recorded header stamps: the
tracker runs on stamps, never on the wall clock) -> the same tracks: every
recorded tracks message comes back byte for byte (ids, positions, velocities,
target flags, stamps and sequence numbers), which is stronger than 1e-9.

It did not hold at first, by two races in the perception service's frame
assembler, both fixed (services/perception/inputs.py): the startup grace for
sensors not heard yet ran from the service's first timer poll rather than from
the first message, so a stream that began more than a second after the service
lost its first frame's second sensor; and the pilot's choice of a stamp, put
right after that stamp's sensors, joined that frame or the next depending on
which subscription thread ran first.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from evaluation.collect import collect
from schemas.codec import encode
from schemas.mcap_io import read_by_topic
from telesocial.secrets import Secrets
from tests.access_probe import REPO, interrupt, session
from tests.helpers import free_port, wait_for

ROBOT = "replaybot"
STEPS = 200
pytestmark = pytest.mark.timeout(240)


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}


def replay(recording: Path, endpoint: str, secrets: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "telesocial.cli", "replay", str(recording), *args]
        + ["--robot", ROBOT, "--connect", endpoint, "--secrets", str(secrets), "--json"],
        cwd=REPO,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_replayed_sensors_give_the_recorded_tracks(tmp_path: Path) -> None:
    recording = tmp_path / "group.mcap"
    collect("group", STEPS, 0, recording, progress=False, perception="tracker")
    recorded = [encode(m.message) for m in read_by_topic(recording)["perception/tracks"]]
    assert len(recorded) == STEPS and any(b'"is_target":true' in r for r in recorded)

    secrets = tmp_path / "secrets"
    store = Secrets(secrets)
    store.ensure()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = (tmp_path / "up.log").open("w")
    up = subprocess.Popen(
        [sys.executable, "-m", "telesocial.cli", "up", "--only", "perception", "--robot", ROBOT]
        + ["--secrets", str(secrets), "--router-listen", endpoint],
        cwd=REPO,
        env=_env(),
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    monitor = None
    try:
        assert wait_for(lambda: "zenoh router listening" in (tmp_path / "up.log").read_text(), 30)
        monitor = session(endpoint, "monitor", store.password_of("monitor"))

        def alive() -> bool:
            replies = monitor.liveliness().get(f"{ROBOT}/alive/perception/*", timeout=0.5)
            return any(r.ok is not None for r in replies)

        assert wait_for(alive, 60, 0.2), (tmp_path / "up.log").read_text()[-3000:]
        got: list[bytes] = []
        lock = threading.Lock()

        def on_tracks(sample: object) -> None:
            with lock:
                got.append(sample.payload.to_bytes())  # type: ignore[attr-defined]

        sub = monitor.declare_subscriber(f"{ROBOT}/perception/tracks", on_tracks)

        # A user whose role may not put the sensors is refused, naming the topic.
        denied = replay(recording, endpoint, secrets, "--topics", "sensors/*", "--user", "monitor")
        _, err = denied.communicate(timeout=60)
        assert denied.returncode == 1 and "may not publish on sensors/laser" in err, err

        # The target is a command: not played without --commands, and not by the `replay`
        # user, whose role may put no command.
        topics = ("--topics", "sensors/*", "base/odom", "pilot/target")
        denied = replay(recording, endpoint, secrets, *topics, "--commands")
        _, err = denied.communicate(timeout=60)
        assert denied.returncode == 1 and "may not publish on pilot/target" in err, err
        played = replay(
            recording, endpoint, secrets, *topics, "--speed", "4", "--commands", "--user", "sim"
        )
        out, err = played.communicate(timeout=120)
        assert played.returncode == 0, err
        assert "PLAYING RECORDED COMMANDS: pilot/target" in err, err
        status = json.loads(out)
        assert status["sent"] == 4 * STEPS and status["skipped"] == 0, status
        wait_for(lambda: len(got) >= STEPS, 10)
        replies = monitor.get(f"{ROBOT}/node/perception/stats", timeout=2)
        stats = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
        counters = stats[0]["counters"] if stats else {}
        print(f"\nperception counters: {counters}")
        # Every frame whole: no scan late for its frame, none dropped, none without odometry.
        assert counters.get("frames") == STEPS, counters
        assert not [k for k in counters if k.startswith(("dropped_", "frames_"))], counters
        sub.undeclare()
    finally:
        if monitor is not None:
            monitor.close()
        interrupt(up, timeout=30)
        log.close()
    same = sum(a == b for a, b in zip(got, recorded, strict=False))
    print(f"\nreplayed {STEPS} frames: {len(got)} tracks messages, {same} byte-identical")
    first = next((i for i, (a, b) in enumerate(zip(got, recorded, strict=False)) if a != b), None)
    assert first is None and len(got) == STEPS, (first, got[first or 0], recorded[first or 0])
