"""What the tests of access control share: the launcher's router in a process of its
own, and raw Zenoh sessions logged in as a given user (or as nobody)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from telesocial.node import Node
from telesocial.secrets import Secrets
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import free_port

REPO = Path(__file__).resolve().parents[1]


class RouterProcess:
    """`telesocial up --only ''`: the embedded router alone, authenticated, with ACL.

    The router must not share the test's process: Zenoh does not filter the
    sessions of the router's own process.
    """

    def __init__(
        self, secrets: Path, robot: str, compose: Path | None = None, tls: bool = False
    ) -> None:
        self.port = free_port()
        self.endpoint = f"{'tls' if tls else 'tcp'}/127.0.0.1:{self.port}"
        self.robot = robot
        self.secrets = Secrets(secrets)
        env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
        self.log = secrets.parent / f"router-{self.port}.log"
        self._log = self.log.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "telesocial.cli", "up", str(compose or REPO / "compose.yaml")]
            + ["--only", "", "--robot", robot, "--secrets", str(secrets)]
            + ["--router-listen", self.endpoint],
            cwd=REPO,
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        deadline = time.monotonic() + 30
        while "zenoh router listening" not in self.log.read_text():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the router did not start: {self.log.read_text()}")
            time.sleep(0.1)

    def stop(self) -> None:
        interrupt(self.proc, timeout=10)
        self._log.close()


def interrupt(proc: subprocess.Popen[bytes], timeout: float) -> None:
    """Ctrl-C to a `telesocial up` we started (its process group); SIGKILL if it hangs."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def session(endpoint: str, user: str | None, password: str | None) -> zenoh.Session:
    """A raw client session (no Node: nothing of ours in between); ZError if refused."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    if user is not None:
        config.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": user, "password": password})
        )
    return zenoh.open(config)


def node_as(router: RouterProcess, user: str, open_timeout: float = 10) -> Node:
    """A Node of ours logged in to `router` as `user` (its password from the secrets),
    under the router's robot prefix, on the wall clock; no token, no signal handlers."""
    args = ZenohArgs(
        mode="client",
        connect=[router.endpoint],
        robot=router.robot,
        clock="wall",
        secrets=router.secrets.dir,
        user=user,
        password=router.secrets.password_of(user),
    )
    return Node(user, args, handle_signals=False, announce=False, open_timeout=open_timeout)
