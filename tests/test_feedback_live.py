"""The live path of the relevance study: button → recording → analysis, over a real router.

The live sim runs the approach task with the wizard driving and a simulated
visitor pressing; `telesocial feedback`, scripted through its stdin, presses too;
the recorder keeps both; `relevance analyze` reads the recording.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from evaluation.relevance.analysis import load_trajectories
from schemas.mcap_io import read_by_topic
from telesocial.cli import main
from tests.helpers import LOADED, wait_for

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")


def _service(router: str, module: str, *args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", module, "--connect", router, "--robot", "testbot", *args],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15 * LOADED)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_button_presses_reach_the_recording_and_the_analysis(router: str, tmp_path: Path) -> None:
    recordings = tmp_path / "rec"
    recorder = _service(router, "services.recorder", "--dir", str(recordings), "--name", "live")
    sim = _service(
        router,
        "services.sim",
        *("--task", "approach", "--seed", "2", "--drive", "pilot", "--speed", "4"),
        *("--visitor", "strict", "--wait-for", "recorder"),
    )
    try:
        assert wait_for(lambda: any(recordings.glob("*.mcap")), timeout=30 * LOADED)
        time.sleep(2.0)
        script = "press\nwait 0.8\nrelease\nwait 0.5\npress\nwait 0.6\nrelease\nquit\n"
        button = subprocess.run(
            [sys.executable, "-m", "telesocial.cli", "feedback", "--connect", router]
            + ["--robot", "testbot", "--visitor", "ana", "--mode", "client"],
            input=script.encode(),
            cwd=ROOT,
            env=ENV,
            capture_output=True,
            timeout=60 * LOADED,
        )
        assert button.returncode == 0, button.stderr.decode()
        assert b"2 presses" in button.stdout
        time.sleep(6.0)  # more of the approach, with the simulated visitor watching
    finally:
        _stop(sim)
        _stop(recorder)
    files = sorted(recordings.glob("*.mcap"))
    assert files
    feedback = [
        r.message
        for f in files
        for r in read_by_topic(f, ["trial/feedback"]).get("trial/feedback", [])
    ]
    ana = [(m.pressed) for m in feedback if m.visitor == "ana"]
    assert ana == [True, False, True, False]
    trajectories = load_trajectories(files)
    assert trajectories and trajectories[0].tags["type"] == "go"  # legs found from the truth
    held = sum(int(t.held.sum()) for t in trajectories)
    assert held >= 10  # ana's 1.4 s held, at least, in 10 Hz ticks (sim time runs 4x)
    out = tmp_path / "analysis"
    assert (
        main(
            [
                "relevance",
                "analyze",
                "--data",
                str(recordings),
                "--out",
                str(out),
                "--splits",
                "1",
                "--stumps",
                "5",
            ]
        )
        == 0
    )
    assert (out / "tables.md").exists()
