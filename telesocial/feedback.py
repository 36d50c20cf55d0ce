"""`telesocial feedback`: the remote visitor's button, in a terminal.

The visitor holds (or toggles) a key while the robot behaves badly; each press
and release goes out on `trial/feedback` as a `Feedback` (pressed, visitor,
note), stamped in stack time, and the recorder keeps it like everything else,
so `telesocial relevance analyze` reads a live trial as it reads the protocol's.

- On a terminal: `--button hold` (default) is down from the first key press and
  up once the key's auto-repeat stops (no key for `--hold-gap` s, longer than a
  terminal's repeat delay); `--button toggle` flips on each space or enter. `q`
  quits. The line shows the button's state, the presses so far and the time held.
- From a pipe (a script, a test): one command a line, `press`, `release`,
  `wait SECONDS` or `quit`.

Any Zenoh client can press too: a put on `<robot>/trial/feedback` with the JSON
`{"header": {"stamp": <stack time>}, "pressed": true, "visitor": "ana"}` and
`{"pressed": false, ...}` to release (schemas/messages.py `Feedback`; the JSON
Schema is in schemas/).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import select
import sys
import time
from collections.abc import Iterator

from schemas.messages import Feedback
from telesocial.client import add_client_args, client_node, not_allowed
from telesocial.node import Node


class Button:
    """Press and release, each published once; counts and time held kept."""

    def __init__(self, node: Node, visitor: str, note: str = "") -> None:
        self.node, self.visitor, self.note = node, visitor, note
        self.pressed = False
        self.presses = 0
        self.held_s = 0.0
        self._since = 0.0

    def set(self, pressed: bool) -> bool:
        """Go to `pressed`; True if that changed the state (and so was published)."""
        if pressed == self.pressed:
            return False
        now = time.monotonic()
        if pressed:
            self.presses += 1
            self._since = now
        else:
            self.held_s += now - self._since
        self.pressed = pressed
        self.node.publish(
            "trial/feedback",
            Feedback(
                header=self.node.header(), pressed=pressed, visitor=self.visitor, note=self.note
            ),
        )
        return True

    def line(self) -> str:
        held = self.held_s + (time.monotonic() - self._since if self.pressed else 0.0)
        state = "\x1b[41m PRESSED \x1b[0m" if self.pressed else " released "
        return f"[{state}] {self.visitor}: {self.presses} presses, held {held:.1f} s"


@contextlib.contextmanager
def _raw_terminal() -> Iterator[None]:
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def run_terminal(button: Button, mode: str, hold_gap: float) -> None:
    print(
        f"feedback: {'hold any key' if mode == 'hold' else 'space or enter toggles'} "
        "while the robot behaves badly; q quits",
        file=sys.stderr,
    )
    last_key = 0.0
    with _raw_terminal():
        while True:
            ready, _, _ = select.select([sys.stdin], [], [], 0.05)
            now = time.monotonic()
            if ready:
                key = os.read(sys.stdin.fileno(), 64).decode(errors="replace")
                if "q" in key.lower():
                    break
                if mode == "toggle":
                    if any(c in key for c in " \n\r"):
                        button.set(not button.pressed)
                else:
                    last_key = now
                    button.set(True)
            elif mode == "hold" and button.pressed and now - last_key > hold_gap:
                button.set(False)
            print("\r" + button.line() + "\x1b[K", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)


def run_script(button: Button, lines: Iterator[str]) -> None:
    for raw in lines:
        words = raw.split()
        if not words:
            continue
        command = words[0].lower()
        if command in ("press", "p", "1"):
            button.set(True)
        elif command in ("release", "r", "0"):
            button.set(False)
        elif command == "wait" and len(words) == 2:
            time.sleep(max(0.0, float(words[1])))
        elif command in ("quit", "q"):
            break
        else:
            raise ValueError(
                f"feedback: unknown command {raw.strip()!r} (press, release, wait S, quit)"
            )


def add_feedback_args(parser: argparse.ArgumentParser) -> None:
    add_client_args(parser)
    parser.add_argument("--visitor", default=os.environ.get("USER", "visitor"), help="your name")
    parser.add_argument("--button", choices=("hold", "toggle"), default="hold", help="(hold)")
    parser.add_argument(
        "--hold-gap", type=float, default=0.6, help="hold mode: seconds without a key = released"
    )
    parser.add_argument("--note", default="", help="a note sent with every press")


def feedback_main(ns: argparse.Namespace) -> int:
    denied = not_allowed(ns, "put", "trial/feedback")
    if denied:
        print(f"telesocial feedback: {denied}", file=sys.stderr)
        return 1
    with client_node(ns, "feedback") as node:
        button = Button(node, ns.visitor, ns.note)
        try:
            if sys.stdin.isatty():
                run_terminal(button, ns.button, ns.hold_gap)
            else:
                run_script(button, iter(sys.stdin.readline, ""))
        except KeyboardInterrupt:
            pass
        except ValueError as exc:
            print(f"telesocial {exc}", file=sys.stderr)
            button.set(False)
            return 2
        finally:
            button.set(False)  # never leave the button down
            time.sleep(0.2)  # let the last put leave before the session closes
    print(f"feedback: {button.presses} presses, held {button.held_s:.1f} s in all")
    return 0
