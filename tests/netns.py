"""Three hosts on one machine: network namespaces, a switch, an impaired link, and the
one place that builds every command the multi-host tests launch.

    robot     10.24.0.1   the Zenoh router (its own `telesocial up` with no service),
                          `up --no-router --only sim,safety,recorder`
    compute   10.24.0.2   `up --no-router --only perception,policy`
    operator  10.24.0.3   the CLI (`telesocial top`, `echo`) and an observer client
    switch    (no address) a Linux bridge joining the three; compute's port goes through
                          a userspace wire (`python -m tests.netns wire`) that delays and
                          drops frames, so the compute<->robot link can be impaired or cut
                          while operator<->robot stays clean

Why a userspace wire and not `tc qdisc ... netem`: a kernel may be built without
sch_netem (the 6.18 Firecracker kernel these tests were written on has neither
CONFIG_NET_SCH_NETEM nor nftables' queue), and the wire works wherever namespaces
do. It copies whole Ethernet frames between two interfaces of the switch namespace
with AF_PACKET sockets, so TCP sees real loss (retransmissions, RTO back-off) and
real delay, as it would with netem. Delay and loss apply to both directions.

Every namespace, interface and process here is the tests' own: names carry a tag of
the test run, `Topology.down()` kills exactly the processes inside those namespaces
and deletes them.

`Launch` is the only code that knows how a router, a service stack, a CLI command or
an observer is started (argv, environment, endpoints): authentication (credentials
per role, TLS off loopback) is a change there and nowhere else.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import random
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable

SUBNET = "10.24.0"
PREFIX_LEN = 24
#: The three hosts and their addresses on the switch.
ADDRESSES = {"robot": f"{SUBNET}.1", "compute": f"{SUBNET}.2", "operator": f"{SUBNET}.3"}
ROUTER_PORT = 7447
SWITCH = "switch"

# AF_PACKET constants (linux/if_packet.h, linux/if_ether.h).
ETH_P_ALL = 0x0003
SOL_PACKET = 263
PACKET_VNET_HDR = 15
PACKET_OUTGOING = 4


# ----------------------------------------------------------------- can we?


def _run(argv: Sequence[str], check: bool = True, timeout: float = 10.0) -> str:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: exit {proc.returncode}: {proc.stderr.strip()}")
    return proc.stdout


def unavailable() -> str | None:
    """Why network namespaces cannot be used here (a skip reason), or None if they can."""
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    probe = f"ts24probe{os.getpid()}"
    try:
        _run(["ip", "netns", "add", probe])
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot create a network namespace: {exc}"
    try:
        _run(["ip", "-n", probe, "link", "add", "vprobe0", "type", "veth", "peer", "vprobe1"])
        _run(["ip", "-n", probe, "link", "add", "brprobe", "type", "bridge"])
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot make veth pairs or a bridge in a namespace: {exc}"
    finally:
        _run(["ip", "netns", "del", probe], check=False)
    return None


# ----------------------------------------------------------------- topology

#: Namespace names: `ts24-<pid of the test process>-<host>`.
_NAME = re.compile(r"ts24-(\d+)-(robot|compute|operator|switch)")


def tag() -> str:
    """This test process's namespace prefix."""
    return f"ts24-{os.getpid()}"


def sweep_stale() -> list[str]:
    """Delete the namespaces a killed test run left (its pid is gone), with what runs in
    them (processes that run started); the names deleted."""
    out = _run(["ip", "netns", "list"], check=False)
    stale = []
    for line in out.splitlines():
        name = line.split()[0] if line.split() else ""
        m = _NAME.fullmatch(name)
        if m and not _alive(int(m.group(1))):
            stale.append(name)
    for name in stale:
        pids = [int(p) for p in _run(["ip", "netns", "pids", name], check=False).split()]
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        _run(["ip", "netns", "del", name], check=False)
    return stale


@dataclass
class Topology:
    """Four namespaces, `<tag>-robot` etc.; `up()` builds them, `down()` removes them."""

    tag: str
    namespaces: dict[str, str] = field(init=False)
    wire: Wire | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.namespaces = {h: f"{self.tag}-{h}" for h in (*ADDRESSES, SWITCH)}

    def address(self, host: str) -> str:
        return ADDRESSES[host]

    def exec_argv(self, host: str, argv: Sequence[str]) -> list[str]:
        """`argv` run inside `host`'s namespace (ip netns exec execs it: same pid)."""
        return ["ip", "netns", "exec", self.namespaces[host], *argv]

    def up(self) -> None:
        sw = self.namespaces[SWITCH]
        try:
            for ns in self.namespaces.values():
                _run(["ip", "netns", "add", ns])
                _run(["ip", "-n", ns, "link", "set", "lo", "up"])
            _run(["ip", "-n", sw, "link", "add", "br0", "type", "bridge"])
            _run(["ip", "-n", sw, "link", "set", "br0", "up"])
            for host, address in ADDRESSES.items():
                ns = self.namespaces[host]
                port = f"{host[0]}-sw"
                _run(
                    ["ip", "-n", sw, "link", "add", port, "type", "veth", "peer", "eth0"]
                    + ["netns", ns]
                )
                _run(["ip", "-n", ns, "addr", "add", f"{address}/{PREFIX_LEN}", "dev", "eth0"])
                _run(["ip", "-n", ns, "link", "set", "eth0", "up"])
                _run(["ip", "-n", sw, "link", "set", port, "up"])
                if host != "compute":
                    _run(["ip", "-n", sw, "link", "set", port, "master", "br0"])
            # compute's port reaches the bridge through the wire: c-sw <-wire-> c-in | c-br.
            _run(["ip", "-n", sw, "link", "add", "c-in", "type", "veth", "peer", "c-br"])
            for name in ("c-in", "c-br"):
                _run(["ip", "-n", sw, "link", "set", name, "up"])
            _run(["ip", "-n", sw, "link", "set", "c-br", "master", "br0"])
            self.wire = Wire(self.exec_argv(SWITCH, Launch.wire_argv("c-sw", "c-in")))
        except BaseException:
            self.down()
            raise

    def pids(self, host: str) -> list[int]:
        out = _run(["ip", "netns", "pids", self.namespaces[host]], check=False)
        return [int(p) for p in out.split() if p.isdigit()]

    def kill_all(self, timeout: float = 5.0) -> list[int]:
        """SIGTERM, then SIGKILL, every process inside these namespaces (all started by
        the tests); the pids that had to be SIGKILLed."""
        pids = {p for host in self.namespaces for p in self.pids(host)}
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and any(_alive(p) for p in pids):
            time.sleep(0.05)
        killed = [p for p in pids if _alive(p)]
        for pid in killed:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        return killed

    def down(self) -> None:
        if self.wire is not None:
            self.wire.close()
            self.wire = None
        self.kill_all()
        for ns in self.namespaces.values():
            _run(["ip", "netns", "del", ns], check=False)

    def impair(self, delay: float = 0.0, loss: float = 0.0) -> None:
        """Delay (s) and loss (0..1) on the compute<->robot link, both ways."""
        assert self.wire is not None, "topology is not up"
        self.wire.set(delay, loss)

    def heal(self) -> None:
        self.impair(0.0, 0.0)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


# ----------------------------------------------------------------- the wire


class Wire:
    """The `wire` subprocess and its control line (stdin): `set DELAY LOSS`."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = Proc("wire", argv, env=Launch.base_env())
        self.proc.wait_for(r"wire ready .*", timeout=10)

    def set(self, delay: float, loss: float) -> None:
        n = len(self.proc.matching(r"wire set .*"))
        self.proc.send(f"set {delay} {loss}")
        self.proc.wait_for(r"wire set .*", timeout=5, count=n + 1)

    def stats(self) -> dict[str, int]:
        n = len(self.proc.matching(r"wire stats .*"))
        self.proc.send("stats")
        line = self.proc.wait_for(r"wire stats (.*)", timeout=5, count=n + 1)[-1]
        return json.loads(line.group(1))

    def close(self) -> None:
        self.proc.stop(timeout=2)


def wire_main(a: str, b: str) -> int:
    """Copy frames between interfaces `a` and `b`, delayed and dropped as told on stdin.

    PACKET_VNET_HDR keeps the kernel's offload metadata with each frame (a veth hands
    over TSO super-frames with checksums to fill in), so a frame goes out exactly as it
    came in. One FIFO per direction: a fixed delay never reorders.
    """
    socks = {}
    for name in (a, b):
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        s.setsockopt(SOL_PACKET, PACKET_VNET_HDR, 1)
        s.bind((name, 0))
        s.setblocking(False)
        socks[name] = s
    out = {socks[a]: socks[b], socks[b]: socks[a]}
    queues: dict[socket.socket, collections.deque[tuple[float, bytes]]] = {
        s: collections.deque() for s in out
    }
    delay, loss = 0.0, 0.0
    counts = {"passed": 0, "dropped": 0, "errors": 0}
    rng = random.Random(24)
    stdin = sys.stdin.fileno()
    print(f"wire ready {a}<->{b}", flush=True)
    while True:
        now = time.monotonic()
        due = [q[0][0] for q in queues.values() if q]
        timeout = max(0.0, min(due) - now) if due else 1.0
        readable, _, _ = select.select([*out, stdin], [], [], timeout)
        now = time.monotonic()
        for s in readable:
            if s == stdin:
                line = sys.stdin.readline()
                if not line or line.strip() == "quit":
                    return 0
                words = line.split()
                if words[0] == "set":
                    delay, loss = float(words[1]), float(words[2])
                    print(f"wire set delay {delay} loss {loss}", flush=True)
                elif words[0] == "stats":
                    print(f"wire stats {json.dumps(counts)}", flush=True)
                continue
            for _ in range(256):
                try:
                    data, address = s.recvfrom(1 << 17)
                except BlockingIOError:
                    break
                if address[2] == PACKET_OUTGOING:
                    continue
                if loss and rng.random() < loss:
                    counts["dropped"] += 1
                    continue
                queues[out[s]].append((now + delay, data))
        now = time.monotonic()
        for target, queue in queues.items():
            while queue and queue[0][0] <= now:
                _, data = queue.popleft()
                try:
                    target.send(data)
                    counts["passed"] += 1
                except OSError:
                    counts["errors"] += 1


# ----------------------------------------------------------------- processes


class Proc:
    """A subprocess with its output (stdout + stderr) collected line by line."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], cwd: Path = ROOT) -> None:
        self.name = name
        self.argv = argv
        self.proc = subprocess.Popen(
            argv,
            cwd=cwd,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self.times: list[float] = []
        self._cond = threading.Condition()
        self._listeners: list[Callable[[float, str], None]] = []
        self._reader = threading.Thread(target=self._read, name=f"read-{name}", daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def listen(self, fn: Callable[[float, str], None]) -> None:
        """Call `fn(arrival, line)` for every line from now on (on the reader thread)."""
        with self._cond:
            self._listeners.append(fn)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        with contextlib.suppress(ValueError, OSError):
            for raw in self.proc.stdout:
                now = time.monotonic()
                line = raw.rstrip("\n")
                with self._cond:
                    self.lines.append(line)
                    self.times.append(now)
                    listeners = list(self._listeners)
                    self._cond.notify_all()
                for fn in listeners:
                    fn(now, line)
        with self._cond:
            self.lines.append("<EOF>")
            self.times.append(time.monotonic())
            self._cond.notify_all()

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def tail(self, n: int = 40) -> str:
        with self._cond:
            return f"--- {self.name} (pid {self.pid}), last lines:\n" + "\n".join(self.lines[-n:])

    def matching(self, pattern: str) -> list[re.Match[str]]:
        rx = re.compile(pattern)
        with self._cond:
            return [m for m in map(rx.fullmatch, self.lines) if m]

    def wait_for(self, pattern: str, timeout: float = 30.0, count: int = 1) -> list[re.Match[str]]:
        """The first `count` lines matching `pattern` (fullmatch), waiting up to `timeout`."""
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
                        f"{count}x {pattern!r} not seen in {self.name}\n" + self.tail()
                    )
                self._cond.wait(min(left, 0.5))

    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
        """Signal the process (not its group: a launcher stops its own children); wait."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._reader.join(timeout=2)
        with contextlib.suppress(OSError):
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        return self.proc.returncode


# ----------------------------------------------------------------- launching


class Launch:
    """Every command the multi-host tests start: the router, service stacks, CLI commands,
    the observer client and the wire. Nothing else builds an argv or an environment.

    The stack as it runs on real machines: the router listens on TLS (plain TCP off
    loopback is refused) and makes the users on its first start in `secrets`, which
    every other host then shares (the README's "copy the secrets directory"): each
    service logs in as its own user, the CLI and the observer as the operator.
    """

    def __init__(self, topology: Topology, robot: str, compose: Path, secrets: Path) -> None:
        self.topology = topology
        self.robot = robot
        self.compose = compose
        self.secrets = secrets

    # -- where and who

    def endpoint(self) -> str:
        """The router's endpoint, as every other process connects to it."""
        return f"tls/{self.topology.address('robot')}:{ROUTER_PORT}"

    @staticmethod
    def base_env() -> dict[str, str]:
        """This environment, without the caller's TELESOCIAL_* settings, this tree first."""
        env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
        env.update(PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", NO_COLOR="1")
        return env

    def env(self, role: str) -> dict[str, str]:
        """The environment of a process acting as `role` (router, robot, compute,
        operator): the shared secrets directory (users, passwords, the router's CA)."""
        return {**self.base_env(), "TELESOCIAL_SECRETS": str(self.secrets)}

    def zenoh_flags(self, role: str) -> list[str]:
        """The Zenoh flags of a client acting as `role`."""
        return ["--connect", self.endpoint(), "--robot", self.robot]

    # -- what

    def up_argv(self, *args: str, compose: Path | None = None) -> list[str]:
        """`telesocial up COMPOSE ARGS`."""
        return [PYTHON, "-m", "telesocial.cli", "up", str(compose or self.compose), *args]

    def router(self) -> Proc:
        """The router, alone in its own `up` (no service), in the robot namespace."""
        argv = self.up_argv("--only", "", "--robot", self.robot, "--router-listen", self.endpoint())
        return self._start("router", "robot", "router", argv)

    def services(self, host: str, names: Iterable[str], compose: Path | None = None) -> Proc:
        """`up --no-router --connect <router> --only <names>` in `host`'s namespace
        (of `compose`, default the stack's)."""
        argv = self.up_argv(
            "--no-router", *self.zenoh_flags(host), "--only", ",".join(names), compose=compose
        )
        return self._start(f"up-{host}", host, host, argv)

    def cli_argv(self, *args: str, role: str = "operator") -> list[str]:
        """`telesocial ARGS` (a subcommand that talks to the stack) with the client flags."""
        return [PYTHON, "-m", "telesocial.cli", *args, *self.zenoh_flags(role)]

    def cli(
        self, *args: str, host: str = "operator", timeout: float = 30.0
    ) -> subprocess.CompletedProcess[str]:
        """Run one CLI command in `host`'s namespace to the end."""
        argv = self.topology.exec_argv(host, self.cli_argv(*args, role=host))
        return subprocess.run(
            argv, cwd=ROOT, env=self.env(host), capture_output=True, text=True, timeout=timeout
        )

    def observer(self) -> Proc:
        """`python -m tests.netns observe`: a client in the operator namespace that prints
        one JSON line per message it watches (see `observe_main`)."""
        argv = [PYTHON, "-m", "tests.netns", "observe", *self.zenoh_flags("operator")]
        return self._start("observer", "operator", "operator", argv)

    @staticmethod
    def wire_argv(a: str, b: str) -> list[str]:
        return [PYTHON, "-m", "tests.netns", "wire", a, b]

    def _start(self, name: str, host: str, role: str, argv: list[str]) -> Proc:
        return Proc(name, self.topology.exec_argv(host, argv), env=self.env(role), cwd=ROOT)


# ----------------------------------------------------------------- entry points


#: What the observer prints of each topic it watches (besides its key and arrival time).
WATCHED = ("base/cmd_vel", "policy/cmd_vel", "perception/tracks", "safety/status", "clock")


def _fields(name: str, message: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"stamp": message.header.stamp}
    if name.endswith("cmd_vel"):
        out.update(v=message.v, w=message.omega, src=message.source, limits=message.limits)
    elif name == "safety/status":
        out.update(
            state=message.state,
            src=message.source,
            reasons=message.reasons,
            counters=message.counters,
        )
    elif name == "perception/tracks":
        out.update(n=len(message.tracks))
    return out


def observe_main(argv: list[str]) -> int:
    """A client (`telesocial.client`'s flags and node) printing JSON lines:

    {"t": monotonic arrival, "key": topic, ...fields} for each WATCHED message,
    {"t", "alive": service, "instance", "up": bool} for each liveliness change, and on a
    `probe` line on stdin, {"t", "probe": {service: [instances]}} from a fresh session
    (not this one, which may still be reconnecting).
    """
    from schemas.codec import decode
    from schemas.topics import TOPICS, relative
    from telesocial.client import add_client_args, client_node
    from telesocial.instances import live_instances
    from telesocial.zenoh_config import zenoh_args

    parser = argparse.ArgumentParser(prog="python -m tests.netns observe")
    add_client_args(parser)
    ns = parser.parse_args(argv)
    lock = threading.Lock()

    def emit(record: dict[str, Any]) -> None:
        line = json.dumps(record)
        with lock:
            print(line, flush=True)

    def probe() -> None:
        import zenoh

        t0 = time.monotonic()
        try:
            session = zenoh.open(zenoh_args(ns).zenoh_config())
        except Exception as exc:  # zenoh.ZError: no router there (yet)
            emit({"t": t0, "probe": None, "error": str(exc)[:200]})
            return
        try:
            found = live_instances(session, ns.robot, timeout=1.0)
        finally:
            session.close()
        emit({"t": t0, "probe": found})

    with client_node(ns, "observe") as node:

        def on_raw(raw: Any) -> None:
            name = relative(node.robot, raw.key)
            if name not in WATCHED:
                return
            # The arrival on the monotonic clock the tests time with (raw.received is wall).
            t = time.monotonic() - (time.time() - raw.received)
            try:
                message = decode(raw.payload, TOPICS[name].type)
            except Exception as exc:
                emit({"t": t, "key": name, "bad": str(exc)[:200]})
                return
            emit({"t": t, "key": name, **_fields(name, message)})

        node.subscribe_raw(node.key("**"), on_raw, capacity=4096)
        node.watch_alive(
            lambda service, instance, up: emit(
                {"t": time.monotonic(), "alive": service, "instance": instance, "up": up}
            )
        )
        emit({"t": time.monotonic(), "ready": True})
        while not node.stopping:  # SIGTERM stops the node; stdin EOF or `quit` too
            if not select.select([sys.stdin], [], [], 0.2)[0]:
                continue
            line = sys.stdin.readline()
            if not line or line.strip() == "quit":
                break
            if line.strip() == "probe":
                threading.Thread(target=probe, daemon=True).start()
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command, rest = argv[0], argv[1:]
    if command == "wire":
        return wire_main(*rest)
    if command == "observe":
        return observe_main(rest)
    raise SystemExit(f"unknown command {command!r}: wire, observe")


if __name__ == "__main__":
    sys.exit(main())
