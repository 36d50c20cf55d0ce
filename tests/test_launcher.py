"""`telesocial up`: the real launcher as a subprocess, on loopback, with tiny services.

Each service is a small Python script in tmp_path that prints its pid, so the
tests can check that every process the launcher started is gone at the end.
"""

from __future__ import annotations

import io
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from telesocial.compose import ServiceSpec
from telesocial.instances import instance_id
from telesocial.launcher import (
    Backoff,
    LogMux,
    Supervisor,
    child_environment,
    connect_endpoint,
    local_command,
    should_restart,
)
from tests.helpers import free_port

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.timeout(60)

SLEEPER = """
import os, signal, subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
print("pid", os.getpid(), flush=True)
print("pid", child.pid, "(grandchild)", flush=True)
print("env", os.environ["TELESOCIAL_CONNECT"], os.environ["TELESOCIAL_ROBOT"],
      os.environ.get("FROM_COMPOSE"), flush=True)
print("to stderr", file=sys.stderr, flush=True)
def bye(*_):
    print("bye", flush=True)
    child.wait()  # it got the group's SIGTERM too
    sys.exit(0)
signal.signal(signal.SIGTERM, bye)
print("ready", flush=True)
while True:
    time.sleep(1)
"""

CRASH = """
import os, sys
print("pid", os.getpid(), flush=True)
sys.exit(3)
"""

STUBBORN = """
import os, signal, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
print("pid", os.getpid(), flush=True)
print("ready", flush=True)
while True:
    time.sleep(1)
"""

EXIT_WITH = """
import os, sys
print("pid", os.getpid(), "exiting", sys.argv[1], flush=True)
sys.exit(int(sys.argv[1]))
"""

HELLO = """
import os, sys, time
print("pid", os.getpid(), flush=True)
print("hello from", sys.argv[1], flush=True)
while True:
    time.sleep(1)
"""

ROUTER = "  zenoh:\n    image: eclipse/zenoh:1.10.2\n"


def pid_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    try:  # a zombie nobody reaped yet is dead too
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


def write_compose(tmp_path: Path, services: str, scripts: dict[str, str]) -> Path:
    for name, body in scripts.items():
        (tmp_path / f"{name}.py").write_text(textwrap.dedent(body))
    path = tmp_path / "compose.yaml"
    path.write_text("services:\n" + services)
    return path


class Up:
    """`python -m telesocial.launcher up ...` with its output collected line by line."""

    def __init__(self, compose: Path, *args: str, port: int | None = None) -> None:
        self.port = port if port is not None else free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
        env["NO_COLOR"] = "1"
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "telesocial.launcher",
                "up",
                str(compose),
                "--router-listen",
                f"tcp/127.0.0.1:{self.port}",
                # Supervision, not access control (tests/test_access*.py): an open router.
                *(() if "--secrets" in args else ("--no-auth",)),
                *args,
            ],
            cwd=REPO,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self.lines.append("<EOF>")
            self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout: float = 15.0, count: int = 1) -> list[re.Match]:
        """The first `count` lines matching `pattern` (re.fullmatch), waiting up to timeout."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                found = [m for m in map(rx.fullmatch, self.lines) if m]
                if len(found) >= count:
                    return found[:count]
                left = deadline - time.monotonic()
                if left <= 0 or (self.lines and self.lines[-1] == "<EOF>"):
                    raise AssertionError(
                        f"{count}x {pattern!r} not seen; output:\n" + "\n".join(self.lines)
                    )
                self._cond.wait(left)

    def matching(self, pattern: str) -> list[re.Match]:
        rx = re.compile(pattern)
        with self._cond:
            return [m for m in map(rx.fullmatch, self.lines) if m]

    def pids(self) -> set[int]:
        """Every pid the children and the launcher's `started` lines reported."""
        return {int(m.group(1)) for m in self.matching(r".*\| (?:pid|started .*, pid) (\d+).*")}

    def signal(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> tuple[int, float]:
        """Send `sig`, wait for the exit; return (exit code, seconds it took)."""
        t0 = time.monotonic()
        self.proc.send_signal(sig)
        rc = self.wait(timeout)
        return rc, time.monotonic() - t0

    def wait(self, timeout: float = 10.0) -> int:
        rc = self.proc.wait(timeout=timeout)
        self._reader.join(timeout=5)
        return rc

    def cleanup(self) -> None:
        """Kill what is left if a test failed half-way (only processes this test started)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        for pid in self.pids():
            if not pid_gone(pid):
                os.kill(pid, signal.SIGKILL)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


@pytest.fixture
def launch() -> Iterator:
    started: list[Up] = []

    def start(compose: Path, *args: str, port: int | None = None) -> Up:
        up = Up(compose, *args, port=port)
        started.append(up)
        return up

    yield start
    for up in started:
        up.cleanup()


def alive_tokens(port: int, robot: str, timeout: float = 5.0) -> list[str]:
    """Liveliness tokens under `<robot>/alive/` seen by a client of the router on `port`."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    try:
        deadline = time.monotonic() + timeout
        while True:
            keys = [
                str(r.ok.key_expr)
                for r in session.liveliness().get(f"{robot}/alive/**", timeout=2.0)
                if r.ok is not None
            ]
            if keys or time.monotonic() > deadline:
                return keys
            time.sleep(0.1)
    finally:
        session.close()


def assert_all_gone(pids: set[int], timeout: float = 3.0) -> None:
    deadline = time.monotonic() + timeout
    while (alive := [p for p in pids if not pid_gone(p)]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive, f"still alive: {alive}"


# ------------------------------------------------------------------ end to end


def test_up_logs_restarts_serves_zenoh_and_stops_on_sigint(tmp_path: Path, launch) -> None:
    compose = write_compose(
        tmp_path,
        ROUTER + "  sleeper:\n"
        "    command: [python, sleeper.py]\n"
        "    environment:\n"
        "      TELESOCIAL_CONNECT: tcp/zenoh:7447\n"
        "      FROM_COMPOSE: yes-it-is\n"
        "    depends_on: [zenoh]\n"
        "    restart: unless-stopped\n"
        "  crash:\n"
        "    command: python crash.py\n"
        "    restart: on-failure:2\n"
        "  stubborn:\n"
        "    command: [python3, stubborn.py]\n",
        {"sleeper": SLEEPER, "crash": CRASH, "stubborn": STUBBORN},
    )
    up = launch(compose, "--robot", "testbot", "--stop-timeout", "1")

    up.wait_for(
        r"up +\| zenoh router listening on tcp/127\.0\.0\.1:\d+,"
        r" token testbot/alive/router/[\w.-]+:\d+"
    )
    up.wait_for(r"up +\| zenoh \(eclipse/zenoh:1\.10\.2\) is not run locally.*")
    # Prefixed, padded to the longest name ("stubborn"), stdout and stderr alike.
    up.wait_for(r"sleeper  \| ready")
    up.wait_for(r"stubborn \| ready")
    up.wait_for(r"sleeper  \| to stderr")
    env = up.wait_for(r"sleeper  \| env (\S+) (\S+) (\S+)")[0]
    assert env.groups() == (f"tcp/127.0.0.1:{up.port}", "testbot", "yes-it-is")

    # The crashing service: reported with its code, restarted exactly twice, given up.
    up.wait_for(r"up +\| crash: giving up after 2 restarts", timeout=20)
    assert len(up.matching(r"up +\| crash exited with code 3")) == 3
    assert len(up.matching(r"crash +\| pid \d+")) == 3
    assert len(up.matching(r"up +\| restarting crash in .*")) == 2
    assert not up.matching(r"up +\| restarting (sleeper|stubborn).*")

    # The embedded router serves a zenoh client and carries the liveliness token.
    # Its instance is the launcher: host and pid, what `up --replace` stops.
    assert alive_tokens(up.port, "testbot") == [f"testbot/alive/router/{instance_id(up.proc.pid)}"]

    pids = up.pids()
    assert len(pids) >= 6  # sleeper, its grandchild, stubborn, crash x3
    rc, took = up.signal(signal.SIGINT)
    assert rc == 0, up.output
    assert took < 6, f"took {took:.1f} s"
    up.wait_for(r"sleeper  \| bye")
    up.wait_for(r"up +\| stubborn did not stop after 1 s: SIGKILL")
    up.wait_for(r"up +\| router closed")
    up.wait_for(r"up +\|   crash +restarts 2  last exit code 3 \(gave up\)")
    up.wait_for(r"up +\|   sleeper +restarts 0  last exit code 0")
    assert_all_gone(pids)


def test_only_starts_just_the_named_services(tmp_path: Path, launch) -> None:
    compose = write_compose(
        tmp_path,
        ROUTER
        + "  alpha:\n    command: [python, hello.py, alpha]\n    depends_on: [zenoh]\n"
        + "  beta:\n    command: [python, hello.py, beta]\n    depends_on: [alpha]\n"
        + "  gamma:\n    command: [python, hello.py, gamma]\n",
        {"hello": HELLO},
    )
    up = launch(compose, "--only", "beta,gamma")
    up.wait_for(r"beta  \| hello from beta")
    up.wait_for(r"gamma \| hello from gamma")
    up.wait_for(r"up +\| only: beta, gamma")
    time.sleep(0.3)
    assert not up.matching(r"alpha.*") and not up.matching(r".*started alpha.*")
    pids = up.pids()
    rc, took = up.signal(signal.SIGTERM)
    assert rc == 0 and took < 6, up.output
    assert_all_gone(pids)


def test_only_with_an_unknown_service_fails(tmp_path: Path, launch) -> None:
    compose = write_compose(tmp_path, ROUTER, {})
    up = launch(compose, "--only", "ghost")
    assert up.wait(timeout=15) == 2
    assert "ghost" in up.output and "unknown" in up.output


def test_router_alone_stays_up_until_signalled(tmp_path: Path, launch) -> None:
    compose = write_compose(tmp_path, ROUTER, {})
    up = launch(compose)
    up.wait_for(r"up +\| no service to run: keeping the router up.*")
    assert alive_tokens(up.port, "robot") == [f"robot/alive/router/{instance_id(up.proc.pid)}"]
    time.sleep(0.5)
    assert up.proc.poll() is None
    rc, took = up.signal(signal.SIGINT)
    assert rc == 0 and took < 5, up.output


def test_up_ends_when_every_service_has_ended(tmp_path: Path, launch) -> None:
    compose = write_compose(
        tmp_path,
        ROUTER
        + "  ok:\n    command: [python, exit_with.py, '0']\n    restart: on-failure\n"
        + "  bad:\n    command: [python, exit_with.py, '3']\n    restart: 'no'\n",
        {"exit_with": EXIT_WITH},
    )
    up = launch(compose)
    assert up.wait(timeout=15) == 1, up.output
    up.wait_for(r"up +\| bad exited with code 3")
    up.wait_for(r"up +\| bad is not restarted \(restart: no\)")
    up.wait_for(r"up +\| every service has ended; exit code 1")
    assert_all_gone(up.pids())
    ok_only = launch(compose, "--only", "ok")
    assert ok_only.wait(timeout=15) == 0, ok_only.output


def test_router_port_taken_fails_clearly(tmp_path: Path, launch) -> None:
    compose = write_compose(
        tmp_path, ROUTER + "  svc:\n    command: [python, hello.py, svc]\n", {"hello": HELLO}
    )
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        up = launch(compose, port=busy.getsockname()[1])
        assert up.wait(timeout=15) == 1
    assert "already in use" in up.output
    assert "started svc" not in up.output


# ------------------------------------------------------------------ in-process


def spec(name: str, command: list[str], restart: str = "no", retries: int | None = None):
    return ServiceSpec(
        name=name,
        command=command,
        restart=restart,  # type: ignore[arg-type]
        max_retries=retries,
    )


@pytest.mark.parametrize(
    ("restart", "retries", "code", "restarts", "expected"),
    [
        ("no", None, 1, 0, False),
        ("no", None, 0, 0, False),
        ("always", None, 0, 99, True),
        ("unless-stopped", None, 1, 99, True),
        ("on-failure", None, 0, 0, False),
        ("on-failure", None, 1, 99, True),
        ("on-failure", 2, 3, 1, True),
        ("on-failure", 2, 3, 2, False),
        ("on-failure", 0, 3, 0, False),
        ("on-failure", 2, -9, 0, True),
    ],
)
def test_should_restart(restart, retries, code, restarts, expected) -> None:
    assert should_restart(spec("s", ["x"], restart, retries), code, restarts) is expected


def test_backoff_doubles_to_the_cap_and_resets_after_a_healthy_run() -> None:
    b = Backoff()
    assert [b.next_delay(1.0) for _ in range(7)] == [0.5, 1, 2, 4, 8, 10, 10]
    assert b.next_delay(30.0) == 0.5
    assert b.next_delay(0.1) == 1


def test_command_and_environment_of_a_child() -> None:
    assert local_command(["python", "-m", "x"]) == [sys.executable, "-m", "x"]
    assert local_command(["python3", "a.py"])[0] == sys.executable
    assert local_command(["sh", "-c", "python"]) == ["sh", "-c", "python"]
    s = ServiceSpec("s", ["x"], environment={"TELESOCIAL_CONNECT": "tcp/zenoh:7447", "A": "1"})
    env = child_environment(
        s, {"TELESOCIAL_CONNECT": "tcp/127.0.0.1:7447"}, base={"A": "0", "B": "2", "PATH": "/bin"}
    )
    assert env["TELESOCIAL_CONNECT"] == "tcp/127.0.0.1:7447"
    assert (env["A"], env["B"]) == ("1", "2")
    assert env["PATH"].split(os.pathsep) == [str(Path(sys.executable).parent), "/bin"]


def test_connect_endpoint_of_a_listen_endpoint() -> None:
    assert connect_endpoint("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"
    assert connect_endpoint("tcp/0.0.0.0:7448") == "tcp/127.0.0.1:7448"
    assert connect_endpoint("tcp/[::]:7447") == "tcp/[::1]:7447"
    assert connect_endpoint("tcp/10.0.0.2:7447#iface=eth0") == "tcp/10.0.0.2:7447"


def test_log_mux_pads_and_colours() -> None:
    buf = io.StringIO()
    log = LogMux(["a", "longname"], buf, color=False)
    log.line("a", "x")
    log.up("y")
    assert buf.getvalue() == "a        | x\nup       | y\n"
    coloured = io.StringIO()
    LogMux(["a"], coloured, color=True).line("a", "x")
    assert coloured.getvalue().startswith("\x1b[") and "a  |" in coloured.getvalue()


def test_supervisor_in_process(tmp_path: Path) -> None:
    buf = io.StringIO()
    crash = [sys.executable, "-c", "print('boom'); raise SystemExit(4)"]
    ok = [sys.executable, "-c", "print('fine')"]
    services = [spec("crash", crash, "on-failure", 1), spec("ok", ok, "no")]
    sup = Supervisor(
        services,
        cwd=tmp_path,
        log=LogMux([s.name for s in services], buf, color=False),
        backoff=lambda: Backoff(start=0.01),
    )
    sup.start()
    stop = threading.Event()
    timer = threading.Timer(15, stop.set)
    timer.start()
    try:
        assert sup.run(stop, interval=0.02) is True
    finally:
        timer.cancel()
        sup.stop()
    out = buf.getvalue()
    assert out.count("crash | boom") == 2 and "ok    | fine" in out
    assert sup.runs["crash"].restarts == 1 and sup.runs["crash"].gave_up
    assert sup.runs["ok"].last_exit == 0
    assert sup.exit_code() == 1
    assert_all_gone(set(sup.pids()))


def test_no_router_points_the_services_at_the_external_one(tmp_path: Path, launch) -> None:
    compose = write_compose(
        tmp_path,
        ROUTER + "  env:\n    command: [python, print_env.py]\n",
        {"print_env": "import os\nprint(os.environ['TELESOCIAL_CONNECT'])\n"},
    )
    port = free_port()
    up = launch(compose, "--no-router", "--connect", f"tcp/127.0.0.1:{port}", port=port)
    assert up.wait(timeout=15) == 0, up.output
    up.wait_for(rf"env \| tcp/127\.0\.0\.1:{port}")
    up.wait_for(r"up +\| zenoh .* the external router at .* replaces it")
    assert "router listening" not in up.output
