"""The console's cost and speed: message -> drawn in the browser, and the control path
with and without two browsers watching, side by side in one run.

    .venv/bin/python bench/console_latency.py [--segment 12] [--rounds 2]

Starts `telesocial up` (compose.yaml as it is, authenticated, the console on a
free port, recordings in a temporary folder) and an independent subscriber. In
alternating segments of `--segment` seconds — no browser, then two headless
Chromium pages logged in as the operator, `--rounds` times — it times the
control path: a `sensors/laser` frame's arrival to the arrival of the
`policy/cmd_vel` carrying its stamp (perception + policy, event-driven), and to
the first `base/cmd_vel` from safety after that (safety publishes on its own
20 Hz timer, so up to 50 ms of its phase is in this figure, with or without
browsers). In the browsers: a `perception/tracks` message's arrival at the
console to the end of the animation frame that drew it (the bridge stamps each
message with its arrival, the page reads the clock after drawing; one machine,
one clock), which includes the outbox's up-to-50 ms batching (20 Hz) and the
wait for the next frame.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas.codec import decode
from schemas.messages import Detections, Twist
from tests.console_browser import Stack, chromium_path, log_in

ROBOT = "consolebench"


class ControlPath:
    """laser arrival -> policy/cmd_vel of its stamp -> the next base/cmd_vel."""

    def __init__(self, stack: Stack) -> None:
        assert stack.watch is not None
        s = stack.watch.session
        self.lock = threading.Lock()
        self.laser: dict[float, float] = {}
        self.waiting: list[tuple[float, float]] = []  # (laser arrival, policy arrival)
        self.samples: list[tuple[float, float, float]] = []  # (at, to policy, to base)
        self.recording = False
        self._subs = [
            s.declare_subscriber(f"{ROBOT}/sensors/laser", self.on_laser),
            s.declare_subscriber(f"{ROBOT}/policy/cmd_vel", self.on_policy),
            s.declare_subscriber(f"{ROBOT}/base/cmd_vel", self.on_base),
        ]

    def on_laser(self, sample: object) -> None:
        now = time.monotonic()
        stamp = decode(sample.payload.to_bytes(), Detections).header.stamp  # type: ignore[attr-defined]
        with self.lock:
            self.laser[stamp] = now
            if len(self.laser) > 200:
                self.laser.pop(next(iter(self.laser)))

    def on_policy(self, sample: object) -> None:
        now = time.monotonic()
        stamp = decode(sample.payload.to_bytes(), Twist).header.stamp  # type: ignore[attr-defined]
        with self.lock:
            seen = self.laser.pop(stamp, None)
            if seen is not None:
                self.waiting.append((seen, now))

    def on_base(self, sample: object) -> None:
        now = time.monotonic()
        twist = decode(sample.payload.to_bytes(), Twist)  # type: ignore[attr-defined]
        if twist.source != "policy":
            return
        with self.lock:
            if self.recording:
                for seen, policy in self.waiting:
                    self.samples.append((now, policy - seen, now - seen))
            self.waiting = []

    def take(self) -> list[tuple[float, float, float]]:
        with self.lock:
            out, self.samples = self.samples, []
            return out

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    values = sorted(values)
    return values[min(len(values) - 1, round(q / 100 * (len(values) - 1)))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segment", type=float, default=12.0, help="seconds per segment")
    parser.add_argument("--rounds", type=int, default=2, help="no-browser/browser pairs")
    ns = parser.parse_args()
    chromium = chromium_path()
    if chromium is None:
        print("no Chromium (bash scripts/setup.sh installs it)", file=sys.stderr)
        return 1
    from playwright.sync_api import sync_playwright

    results: dict[str, list[tuple[float, float, float]]] = {"none": [], "two": []}
    drawn: list[float] = []
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        stack = Stack(Path(tmp), ROBOT)
        browser = p.chromium.launch(executable_path=chromium, headless=True, args=["--no-sandbox"])
        path = None
        try:
            stack.start()
            path = ControlPath(stack)
            time.sleep(3.0)  # past the policy's first ticks
            for _ in range(ns.rounds):
                path.recording = True
                time.sleep(ns.segment)
                results["none"] += path.take()
                path.recording = False
                contexts = [browser.new_context() for _ in range(2)]
                pages = [c.new_page() for c in contexts]
                for page in pages:
                    log_in(page, stack.url, "operator", stack.password("operator"))
                    page.evaluate("window.consoleState.latency = []")
                time.sleep(2.0)  # both drawing
                path.take()
                for page in pages:
                    page.evaluate("window.consoleState.latency = []")
                path.recording = True
                time.sleep(ns.segment)
                results["two"] += path.take()
                path.recording = False
                for page in pages:
                    drawn += page.evaluate("window.consoleState.latency")
                for c in contexts:
                    c.close()
                time.sleep(2.0)  # the browsers gone
                path.take()
        finally:
            if path is not None:
                path.close()
            browser.close()
            stack.stop()
    print(f"console bench: {ns.rounds} x {ns.segment:g} s a side, group task, DBSoC driving")
    print(f"{'control path (ms)':<34} {'no browser':>20} {'two browsers':>20}")
    for label, index in (("laser -> policy/cmd_vel", 1), ("laser -> base/cmd_vel", 2)):
        cells = []
        for side in ("none", "two"):
            values = [s[index] * 1000 for s in results[side]]
            cells.append(f"p50 {pct(values, 50):5.1f} p99 {pct(values, 99):5.1f}")
        print(f"{label:<34} {cells[0]:>20} {cells[1]:>20}")
    print(f"{'frames measured':<34} {len(results['none']):>20} {len(results['two']):>20}")
    print(
        f"browser: perception/tracks arrival -> drawn, {len(drawn)} messages over both pages: "
        f"p50 {pct(drawn, 50):.1f} ms, p99 {pct(drawn, 99):.1f} ms, "
        f"mean {statistics.fmean(drawn) if drawn else float('nan'):.1f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
