"""What the console's browser tests share: the system Chromium, the stack, a login.

Chromium comes from Debian's packages (scripts/setup.sh installs it where it is
missing; `playwright install` downloads are not reachable here), launched by
Playwright with `executable_path`. The stack is `telesocial up` on compose.yaml
as it is, authenticated, with the console on a free port and the recorder
writing under the test's folder.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml
import zenoh

from schemas.codec import decode
from schemas.messages import Feedback, Odometry, PolicyStatus, SafetyStatus, Twist
from telesocial.secrets import Secrets
from tests.access_probe import REPO, interrupt, session
from tests.helpers import free_port, wait_for

CHROMIUM_ENV = "TELESOCIAL_CHROMIUM"


def chromium_path() -> str | None:
    """The system Chromium (`$TELESOCIAL_CHROMIUM`, else chromium on the PATH)."""
    given = os.environ.get(CHROMIUM_ENV)
    if given:
        return given if Path(given).is_file() else None
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def stack_compose(folder: Path) -> Path:
    """compose.yaml as it is, the recorder writing to `folder/recordings`."""
    data = yaml.safe_load((REPO / "compose.yaml").read_text())
    data["services"]["recorder"]["command"] = [
        *["python", "-m", "services.recorder", "--dir", str(folder / "recordings")],
    ]
    (folder / "models").symlink_to(REPO / "models", target_is_directory=True)
    path = folder / "compose.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


class Stack:
    """`telesocial up` with the console; `watch` is an independent subscriber (monitor)."""

    def __init__(self, folder: Path, robot: str) -> None:
        self.robot = robot
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.url = f"http://127.0.0.1:{free_port()}"
        self.secrets = Secrets(folder / "secrets")
        self.secrets.ensure()
        self.secrets.add("ana", "visitor")
        env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
        env["TELESOCIAL_CONSOLE_LISTEN"] = self.url.removeprefix("http://")
        self.log = folder / "up.log"
        self._log = self.log.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "telesocial.cli", "up", str(stack_compose(folder))]
            + ["--robot", robot, "--secrets", str(self.secrets.dir)]
            + ["--router-listen", self.endpoint],
            cwd=REPO,
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.watch: Watch | None = None

    def start(self) -> None:
        assert wait_for(lambda: "console on http" in self.log.read_text(), timeout=90), self.tail()
        self.watch = Watch(self)
        alive = wait_for(lambda: self.watch is not None and self.watch.ready(), timeout=90)
        assert alive, self.tail()

    def password(self, user: str) -> str:
        password = self.secrets.password_of(user)
        assert password is not None
        return password

    def tail(self) -> str:
        return self.log.read_text()[-4000:]

    def stop(self) -> None:
        if self.watch is not None:
            self.watch.close()
        interrupt(self.proc, timeout=30)
        self._log.close()


class Watch:
    """Base commands, odometry, the policy's and safety's status and the button, as an
    independent subscriber (the monitor role) sees them, with arrival times."""

    def __init__(self, stack: Stack) -> None:
        import zenoh.ext

        self.lock = threading.Lock()
        self.base: list[tuple[float, Twist]] = []
        self.odom: list[tuple[float, Odometry]] = []
        self.feedback: list[Feedback] = []
        self.policy: PolicyStatus | None = None
        self.safety: SafetyStatus | None = None
        self.session = session(stack.endpoint, "monitor", stack.password("monitor"))
        r = stack.robot

        def keep(attr: str, kind: Any, limit: int = 4000) -> Any:
            def on(sample: zenoh.Sample) -> None:
                with self.lock:
                    items = getattr(self, attr)
                    items.append((time.monotonic(), decode(sample.payload.to_bytes(), kind)))
                    del items[:-limit]

            return on

        def state(attr: str, kind: Any) -> Any:
            return lambda s: setattr(self, attr, decode(s.payload.to_bytes(), kind))

        history = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1)
        self._subs = [
            self.session.declare_subscriber(f"{r}/base/cmd_vel", keep("base", Twist)),
            self.session.declare_subscriber(f"{r}/base/odom", keep("odom", Odometry)),
            self.session.declare_subscriber(
                f"{r}/trial/feedback",
                lambda s: self.feedback.append(decode(s.payload.to_bytes(), Feedback)),
            ),
            zenoh.ext.declare_advanced_subscriber(
                self.session, f"{r}/policy/status", state("policy", PolicyStatus), history=history
            ),
            zenoh.ext.declare_advanced_subscriber(
                self.session, f"{r}/safety/status", state("safety", SafetyStatus), history=history
            ),
        ]

    def ready(self) -> bool:
        return bool(self.base and self.odom and self.policy is not None)

    def base_since(self, t: float) -> list[tuple[float, Twist]]:
        with self.lock:
            return [(at, m) for at, m in self.base if at >= t]

    def odom_since(self, t: float) -> list[Odometry]:
        with self.lock:
            return [m for at, m in self.odom if at >= t]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


def log_in(page: Any, url: str, user: str, password: str) -> None:
    page.goto(f"{url}/login")
    page.fill("#user", user)
    page.fill("#password", password)
    page.click("#login-button")
    page.wait_for_url(f"{url}/")
    page.wait_for_function("window.consoleState && window.consoleState.role !== ''")
