"""`telesocial up`: run compose.yaml's services as local processes around an embedded router.

The same compose.yaml that `docker compose up` runs with a router container is
run here without Docker:

- The launcher process itself is the Zenoh router: `zenoh.open()` in router
  mode, listening on `--router-listen` (default tcp/127.0.0.1:7447), multicast
  scouting off, with the liveliness token `<robot>/alive/router`. The compose
  service whose image is eclipse/zenoh is not run; the embedded router
  replaces it. With `--no-router` the children connect to an external router
  (`--connect`) instead.
- Every other service (or only those named by `--only`) is a child process,
  started in depends_on order, in the compose file's directory, with the
  compose environment plus `TELESOCIAL_CONNECT` pointing at the local router,
  `TELESOCIAL_ROBOT` and `PYTHONUNBUFFERED=1`. A leading `python`/`python3` in
  the command is this interpreter. Each child leads its own process group, so
  Ctrl-C in the terminal reaches only the launcher, which then stops them.
- Each line a child prints (stdout and stderr) comes out as `name | line`; the
  launcher's own lines as `up | ...`.
- A child that exits is reported with its exit code and restarted per its
  compose restart policy, with exponential backoff (0.5 s doubling to 10 s,
  reset once a run has lasted 30 s). When a service's main process exits, what
  is left of its process group is killed, as Docker does with a container.
- SIGINT, SIGTERM or SIGHUP: SIGTERM to every child's process group, up to
  5 s (`--stop-timeout`) to exit, then SIGKILL; a second signal kills at once.
  The router closes and `up` exits 0: being stopped is how `up` normally ends.
- A launcher that dies without a word (SIGKILL, an OOM kill, a closed SSH
  session) takes its children with it: each gets SIGTERM from the kernel when
  the launcher goes (`prctl(PR_SET_PDEATHSIG)`), and its Node also stops when
  a pipe from the launcher closes (telesocial/lifeline.py).
- One stack per robot: before it starts anything, `up` looks for live services
  of its robot where its services will connect (its router's endpoint, or
  `--connect`) and refuses to start over them, naming them; `--replace`
  stops them first (SIGTERM to their pids, this host only: the old launcher
  stops its own children), then starts. With `--no-router` only the services
  it starts count: one stack may run split over machines.
- `up` ends by itself when no service is running and none will restart:
  0 if every service's last exit code was 0, else 1. With no service to run
  (only the router) it keeps the router up until signalled. Exit 1 also when
  the router cannot start (port taken), 2 for a bad compose file or flag.
- At exit it prints a summary: each service's restarts and last exit code.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, TextIO

from schemas.topics import ROBOT_ENV, default_robot, validate_robot
from telesocial import lifeline, router_config
from telesocial.access import LAUNCHER_ROLE
from telesocial.compose import ComposeError, ServiceSpec, load_compose, start_order
from telesocial.errors import TelesocialError
from telesocial.instances import alive_key, describe, instance_id, live_instances, split_instance
from telesocial.secrets import DEFAULT_DIR, NONE, SECRETS_ENV, Secrets, SecretsError
from telesocial.zenoh_config import (
    CONNECT_ENV,
    DEFAULT_ROUTER,
    PASSWORD_ENV,
    USER_ENV,
    ZenohArgs,
)

UP = "up"
DEFAULT_COMPOSE = "compose.yaml"
DEFAULT_STOP_TIMEOUT = 5.0
BACKOFF_START = 0.5
BACKOFF_MAX = 10.0
HEALTHY_AFTER = 30.0
POLL_INTERVAL = 0.1
#: Liveliness token name of the embedded router, under `<robot>/alive/`.
ROUTER_TOKEN = "router"
#: How long `--replace` waits for the old stack to be gone.
REPLACE_TIMEOUT = 15.0

_PYTHON = re.compile(r"^python(3(\.\d+)?)?$")
_COLORS = ("36", "33", "32", "35", "34", "96", "93", "92", "95", "94")


# ------------------------------------------------------------------- logging


class LogMux:
    """Writes `name | line` for every source, names padded to the longest, one lock."""

    def __init__(
        self, names: Iterable[str], stream: TextIO | None = None, color: bool | None = None
    ) -> None:
        self.stream = stream if stream is not None else sys.stdout
        names = list(names)
        self.width = max((len(n) for n in [*names, UP]), default=len(UP))
        if color is None:
            isatty = getattr(self.stream, "isatty", None)
            color = bool(isatty and isatty()) and not os.environ.get("NO_COLOR")
        self.color = color
        self._colors = {n: _COLORS[i % len(_COLORS)] for i, n in enumerate(names)}
        self._lock = threading.Lock()

    def _prefix(self, name: str) -> str:
        text = f"{name:<{self.width}} |"
        if not self.color:
            return text
        code = "1" if name == UP else self._colors.get(name, "37")
        return f"\x1b[{code}m{text}\x1b[0m"

    def line(self, name: str, text: str) -> None:
        out = f"{self._prefix(name)} {text}\n" if text else f"{self._prefix(name)}\n"
        with self._lock:
            try:
                self.stream.write(out)
                self.stream.flush()
            except (OSError, ValueError):  # closed or broken stdout: nothing to do
                pass

    def up(self, text: str) -> None:
        self.line(UP, text)


# ------------------------------------------------------------ restart policy


def should_restart(spec: ServiceSpec, exit_code: int, restarts: int) -> bool:
    """Whether a service that exited with `exit_code`, restarted `restarts` times, restarts."""
    if spec.restart in ("always", "unless-stopped"):
        return True
    if spec.restart == "on-failure":
        return exit_code != 0 and (spec.max_retries is None or restarts < spec.max_retries)
    return False


@dataclass
class Backoff:
    """Delay before a restart: `start`, doubling up to `maximum`, reset after a healthy run."""

    start: float = BACKOFF_START
    maximum: float = BACKOFF_MAX
    healthy_after: float = HEALTHY_AFTER
    current: float = field(init=False)

    def __post_init__(self) -> None:
        self.current = self.start

    def next_delay(self, ran_for: float) -> float:
        if ran_for >= self.healthy_after:
            self.current = self.start
        delay = self.current
        self.current = min(self.current * 2, self.maximum)
        return delay


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"code {code} (killed by {name})"
    return f"code {code}"


# ----------------------------------------------------------- child processes


def local_command(command: list[str]) -> list[str]:
    """The compose command with a leading python/python3 replaced by this interpreter."""
    if command and _PYTHON.match(command[0]):
        return [sys.executable, *command[1:]]
    return list(command)


def child_environment(
    spec: ServiceSpec, overrides: Mapping[str, str], base: Mapping[str, str] | None = None
) -> dict[str, str]:
    """os.environ + the compose environment + the launcher's overrides.

    The interpreter's bin directory goes first on PATH, so console scripts of
    the launcher's environment (a venv that is not activated) are found.
    """
    env = dict(os.environ if base is None else base)
    env.update(spec.environment)
    env.update(overrides)
    bindir = str(Path(sys.executable).parent)
    path = env.get("PATH", "")
    if bindir not in path.split(os.pathsep):
        env["PATH"] = os.pathsep.join(p for p in (bindir, path) if p)
    return env


def _signal_group(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, sig)


@dataclass
class ServiceRun:
    """What the supervisor knows about one service."""

    spec: ServiceSpec
    backoff: Backoff
    proc: subprocess.Popen[bytes] | None = None
    reader: threading.Thread | None = None
    started_at: float = 0.0
    restarts: int = 0
    last_exit: int | None = None
    next_start_at: float | None = None
    gave_up: bool = False
    #: Every pid this service has had, newest last.
    pids: list[int] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def pending(self) -> bool:
        """Running, or waiting to (re)start."""
        return self.proc is not None or self.next_start_at is not None


class Supervisor:
    """Starts services as child processes, prefixes their output, restarts, stops.

    Plain Python, no Zenoh: drive it with `start()` and `poll()` (or `run()`),
    end it with `stop()`. `overrides` are environment variables set on top of
    each service's compose environment.
    """

    def __init__(
        self,
        services: Iterable[ServiceSpec],
        *,
        cwd: str | os.PathLike[str],
        overrides: Mapping[str, str] | None = None,
        per_service: Mapping[str, Mapping[str, str]] | None = None,
        log: LogMux | None = None,
        stop_timeout: float = DEFAULT_STOP_TIMEOUT,
        backoff: Callable[[], Backoff] = Backoff,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        specs = list(services)
        self.cwd = Path(cwd)
        self.overrides = dict(overrides or {})
        #: Environment of one service only (its credentials), by service name.
        self.per_service = {k: dict(v) for k, v in (per_service or {}).items()}
        self.log = log if log is not None else LogMux([s.name for s in specs])
        self.stop_timeout = stop_timeout
        self.clock = clock
        self.runs: dict[str, ServiceRun] = {s.name: ServiceRun(s, backoff()) for s in specs}
        self._stopping = False
        self._kill_now = threading.Event()
        # The lifeline: every child inherits the read end; this process alone holds the
        # write end, which the kernel closes when this process dies, however it dies.
        self._lifeline_read, self._lifeline_write = os.pipe()

    # -- state

    @property
    def done(self) -> bool:
        """No service is running and none will (re)start."""
        return not any(r.pending for r in self.runs.values())

    def exit_code(self) -> int:
        """0 if every service's last exit code was 0, else 1."""
        return 0 if all(r.last_exit == 0 for r in self.runs.values()) else 1

    def pids(self) -> list[int]:
        return [pid for r in self.runs.values() for pid in r.pids]

    # -- lifecycle

    def start(self, stop: threading.Event | None = None) -> None:
        """Start every service, in the given order (stops early if `stop` gets set)."""
        for run in self.runs.values():
            if stop is not None and stop.is_set():
                return
            self._spawn(run)

    def poll(self) -> None:
        """Reap exited children, schedule restarts, start those that are due."""
        now = self.clock()
        for run in self.runs.values():
            if run.proc is not None:
                code = run.proc.poll()
                if code is not None:
                    self._reaped(run, code)
            if (
                not self._stopping
                and run.proc is None
                and run.next_start_at is not None
                and now >= run.next_start_at
            ):
                run.restarts += 1
                self._spawn(run)

    def run(self, stop: threading.Event, interval: float = POLL_INTERVAL) -> bool:
        """Poll until every service is done (True) or `stop` is set (False)."""
        while not stop.is_set():
            self.poll()
            if self.done:
                return True
            stop.wait(interval)
        return False

    def kill_now(self) -> None:
        """Make a stop in progress (or the next one) SIGKILL without waiting."""
        self._kill_now.set()

    def stop(self, timeout: float | None = None) -> None:
        """SIGTERM every child's group, wait up to `timeout`, SIGKILL the rest. Idempotent."""
        timeout = self.stop_timeout if timeout is None else timeout
        self._stopping = True
        for run in self.runs.values():
            run.next_start_at = None
        alive = [r for r in self.runs.values() if r.proc is not None]
        if alive:
            self.log.up(
                f"stopping {', '.join(r.name for r in alive)} "
                f"(SIGTERM, SIGKILL after {timeout:g} s or on a second Ctrl-C)"
            )
        for run in alive:
            assert run.proc is not None
            _signal_group(run.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        while alive and time.monotonic() < deadline and not self._kill_now.is_set():
            time.sleep(0.05)
            alive = [r for r in alive if not self._check(r)]
        for run in alive:
            assert run.proc is not None
            if self._kill_now.is_set():
                self.log.up(f"{run.name}: SIGKILL at once (second signal)")
            else:
                self.log.up(f"{run.name} did not stop after {timeout:g} s: SIGKILL")
            _signal_group(run.proc.pid, signal.SIGKILL)
        for run in alive:
            assert run.proc is not None
            try:
                code = run.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:  # unkillable (D state): leave it
                self.log.up(f"{run.name} (pid {run.proc.pid}) survived SIGKILL")
                continue
            self._reaped(run, code)
        for run in self.runs.values():
            if run.reader is not None:
                run.reader.join(timeout=1.0)

    def summary(self) -> list[str]:
        width = max((len(n) for n in self.runs), default=0)
        lines = []
        for run in self.runs.values():
            code = "-" if run.last_exit is None else str(run.last_exit)
            note = " (gave up)" if run.gave_up else ""
            lines.append(
                f"{run.name:<{width}}  restarts {run.restarts}  last exit code {code}{note}"
            )
        return lines

    # -- internals

    def _check(self, run: ServiceRun) -> bool:
        """Reap `run` if it has exited; True if it has."""
        assert run.proc is not None
        code = run.proc.poll()
        if code is None:
            return False
        self._reaped(run, code)
        return True

    def _spawn(self, run: ServiceRun) -> None:
        spec = run.spec
        run.next_start_at = None
        argv = local_command(spec.command)
        env = child_environment(spec, {**self.overrides, **self.per_service.get(spec.name, {})})
        env.update(lifeline.child_environment(self._lifeline_read))
        run.started_at = self.clock()
        try:
            proc = subprocess.Popen(
                argv,
                cwd=self.cwd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                pass_fds=(self._lifeline_read,),
                preexec_fn=lifeline.die_with_parent(os.getpid()),
            )
        except OSError as e:
            self.log.up(f"cannot start {run.name} ({shlex.join(argv)}): {e}")
            self._exited(run, 127)
            return
        run.proc = proc
        run.pids.append(proc.pid)
        again = f" (restart {run.restarts})" if run.restarts else ""
        self.log.up(f"started {run.name}{again}, pid {proc.pid}: {shlex.join(spec.command)}")
        assert proc.stdout is not None
        run.reader = threading.Thread(
            target=self._read, args=(run.name, proc.stdout), name=f"up-{run.name}", daemon=True
        )
        run.reader.start()

    def _read(self, name: str, stream: IO[bytes]) -> None:
        with contextlib.suppress(OSError, ValueError):
            for raw in iter(stream.readline, b""):
                self.log.line(name, raw.decode("utf-8", "replace").rstrip("\r\n"))
        with contextlib.suppress(OSError):
            stream.close()

    def _reaped(self, run: ServiceRun, code: int) -> None:
        assert run.proc is not None
        # Like a container: when the main process goes, the rest of its group goes too.
        _signal_group(run.proc.pid, signal.SIGKILL)
        if run.reader is not None:
            run.reader.join(timeout=1.0)  # its last lines before the exit report
        run.proc = None
        run.reader = None
        self._exited(run, code)

    def _exited(self, run: ServiceRun, code: int) -> None:
        run.last_exit = code
        self.log.up(f"{run.name} exited with {describe_exit(code)}")
        if self._stopping:
            return
        if should_restart(run.spec, code, run.restarts):
            delay = run.backoff.next_delay(self.clock() - run.started_at)
            run.next_start_at = self.clock() + delay
            limit = f"/{run.spec.max_retries}" if run.spec.max_retries is not None else ""
            self.log.up(
                f"restarting {run.name} in {delay:g} s "
                f"(restart {run.restarts + 1}{limit}, restart: {run.spec.restart})"
            )
        elif run.spec.restart == "on-failure" and code != 0:
            run.gave_up = True
            self.log.up(f"{run.name}: giving up after {run.restarts} restarts")
        else:
            self.log.up(f"{run.name} is not restarted (restart: {run.spec.restart})")


# -------------------------------------------------------------------- router


class RouterError(TelesocialError, RuntimeError):
    pass


def connect_endpoint(listen: str) -> str:
    """The endpoint a local client uses to reach a router listening on `listen`."""
    endpoint = re.split(r"[#?]", listen, maxsplit=1)[0]
    proto, _, addr = endpoint.partition("/")
    host, sep, port = addr.rpartition(":")
    if sep and host in ("0.0.0.0", ""):
        host = "127.0.0.1"
    elif sep and host in ("[::]", "::"):
        host = "[::1]"
    return f"{proto}/{host}{sep}{port}" if sep else endpoint


class EmbeddedRouter:
    """A Zenoh session in router mode, with the liveliness token
    `<robot>/alive/router/<host>:<pid>` (this launcher's pid: what `--replace` stops).

    It authenticates every session against `secrets` and applies the access
    control generated from the topic table (telesocial/router_config.py); plain
    TCP off loopback is refused. `secrets` None: an open router (`--no-auth`).
    Nothing but the router runs in this process: Zenoh does not filter sessions
    of the router's own process.
    """

    def __init__(
        self, listen: str, robot: str, secrets: Secrets | None, tls_names: list[str] | None = None
    ) -> None:
        import zenoh

        self.listen = listen
        self.token_key = alive_key(robot, ROUTER_TOKEN, instance_id())
        config = zenoh.Config()
        try:
            if secrets is None:  # --no-auth
                router_config.apply(config, router_config.open_settings([listen]))
            else:
                settings = router_config.router_settings(
                    [listen], robot, secrets, tls_names=tls_names
                )
                router_config.apply(config, settings)
        except (router_config.ListenError, SecretsError) as e:
            raise RouterError(str(e)) from None
        try:
            self.session: Any = zenoh.open(config)
        except Exception as e:
            text = str(e)
            if "in use" in text.lower():
                raise RouterError(
                    f"cannot listen on {listen}: address already in use (another router or "
                    "`telesocial up` running? choose --router-listen, or --no-router to use it)"
                ) from None
            raise RouterError(f"cannot start the router on {listen}: {text}") from None
        try:
            self.token: Any = self.session.liveliness().declare_token(self.token_key)
        except Exception:
            self.session.close()
            raise

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.token.undeclare()
        self.session.close()


# ------------------------------------------------------------ one stack per robot


def find_stack(
    endpoints: list[str], robot: str, secrets: Secrets | None = None, timeout: float = 1.0
) -> dict[str, list[str]]:
    """The live service instances of `robot` reachable at `endpoints` ({} if no router
    is, or it would not let the launcher's user of `secrets` in)."""
    import zenoh

    args = ZenohArgs(
        connect=endpoints,
        robot=robot,
        user=LAUNCHER_ROLE if secrets is not None and secrets.exists() else None,
        secrets=secrets.dir if secrets is not None else Path("/nonexistent"),
    )
    try:
        session = zenoh.open(args.zenoh_config())
    except Exception:  # zenoh.ZError: nothing listens there, so nothing runs
        return {}
    try:
        return live_instances(session, robot, timeout=timeout)
    finally:
        session.close()


def stop_stack(
    stack: dict[str, list[str]],
    endpoints: list[str],
    robot: str,
    log: LogMux,
    secrets: Secrets | None = None,
) -> str:
    """SIGTERM the instances of `stack` on this host and wait until none is left.

    Returns "" when the robot's prefix is free, else why not (another host's
    instance, or one that would not stop).
    """
    here, _ = split_instance(instance_id())
    pids: set[int] = set()
    for name, instances in stack.items():
        for instance in instances:
            host, pid = split_instance(instance)
            if pid is None or host != here:
                return f"{name} ({instance}) does not run on this host; stop it there"
            pids.add(pid)
    for pid in sorted(pids):
        log.up(f"--replace: SIGTERM to pid {pid}")
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + REPLACE_TIMEOUT
    while time.monotonic() < deadline:
        if not _overlap(find_stack(endpoints, robot, secrets), set(stack)):
            time.sleep(0.5)  # the old router's port is released just after its session closes
            return ""
        time.sleep(0.25)
    left = describe(_overlap(find_stack(endpoints, robot, secrets), set(stack)))
    return f"{left} still alive after {REPLACE_TIMEOUT:g} s"


def _overlap(stack: dict[str, list[str]], names: set[str] | None) -> dict[str, list[str]]:
    """The part of a live `stack` that is one of `names` (None: all of it)."""
    return {k: v for k, v in stack.items() if names is None or k in names}


# ------------------------------------------------------------------------ up


def run_up(
    compose_path: str | os.PathLike[str],
    *,
    only: set[str] | None = None,
    router_listen: str = DEFAULT_ROUTER,
    robot: str | None = None,
    no_router: bool = False,
    connect: list[str] | None = None,
    stop_timeout: float = DEFAULT_STOP_TIMEOUT,
    stream: TextIO | None = None,
    stop: threading.Event | None = None,
    replace: bool = False,
    secrets_dir: str | os.PathLike[str] | None = None,
    auth: bool = True,
    tls_names: list[str] | None = None,
) -> int:
    """Run `telesocial up`. Returns the exit code (see the module docstring).

    `robot` defaults to $TELESOCIAL_ROBOT or "robot". With `no_router`, children
    connect to `connect` (default $TELESOCIAL_CONNECT or tcp/127.0.0.1:7447).
    Signal handlers are installed only when called from the main thread; from
    another thread, set `stop` to end it. `secrets_dir` (default
    $TELESOCIAL_SECRETS, else `.secrets` beside the compose file) holds the
    users, made on first start, and the TLS files; each service connects as
    the user of its own name. `auth=False` (`--no-auth`): an open router, no
    users, no access control, loopback only.
    """
    robot = default_robot() if robot is None else robot
    early = LogMux([], stream)
    try:
        validate_robot(robot)
        compose = load_compose(compose_path)
        names = start_order(compose, only)
    except (ComposeError, ValueError) as e:
        early.up(f"error: {e}")
        return 2

    routers = [s for s in compose.services.values() if s.is_router]
    specs = [compose.services[n] for n in names if not compose.services[n].is_router]
    log = LogMux([s.name for s in specs], stream)

    if no_router:
        endpoints = connect or [
            e.strip() for e in os.environ.get(CONNECT_ENV, DEFAULT_ROUTER).split(",") if e.strip()
        ]
    else:
        endpoints = [connect_endpoint(router_listen)]
    for r in routers:
        instead = (
            f"the external router at {', '.join(endpoints)}"
            if no_router
            else f"the embedded router on {router_listen}"
        )
        log.up(f"{r.name} ({r.image}) is not run locally: {instead} replaces it")
    if only is not None:
        log.up(f"only: {', '.join(s.name for s in specs) or '(no service)'}")

    if not auth:
        secrets_dir = NONE
        if not no_router and not router_config.is_loopback(router_listen):
            log.up(f"error: --no-auth listens on loopback only, not {router_listen}")
            return 2
        log.up("--no-auth: an open router, no users and no access control (loopback only)")
    elif secrets_dir is None:
        secrets_dir = os.environ.get(SECRETS_ENV) or compose.directory / DEFAULT_DIR
    secrets = Secrets(secrets_dir)
    try:
        if auth and not no_router and secrets.ensure():
            log.up(f"made a user and password per service and role in {secrets.users_file}")
        users = secrets.users() if secrets.exists() else {}
    except SecretsError as e:
        log.up(f"error: {e}")
        return 1
    if auth and no_router and not users:
        # An external router without authentication (a bare zenohd): say so, go on.
        log.up(
            f"no secrets at {secrets.users_file}: the services connect without credentials "
            "(for the robot's router, copy its secrets directory here or give --secrets)"
        )
    credentials: dict[str, dict[str, str]] = {}
    for spec in specs if users else ():
        if spec.name in users:
            credentials[spec.name] = {USER_ENV: spec.name, PASSWORD_ENV: users[spec.name].password}
        else:
            log.up(
                f"warning: no user {spec.name!r} in {secrets.users_file}: the router will refuse "
                f"it (`telesocial users add {spec.name} --role ROLE`)"
            )

    # One stack per robot: a second one would put two limiters on one base.
    # With its own router, anything alive at that endpoint is in the way (the port is
    # one); onto another router, only the services this `up` starts: a stack split
    # over machines (robot: sim, safety, recorder; compute: perception, policy) is one.
    mine = None if not no_router else {s.name for s in specs}
    stack = _overlap(find_stack(endpoints, robot, secrets), mine)
    if stack and not replace:
        log.up(
            f"error: a stack for robot {robot!r} is already running at {', '.join(endpoints)}: "
            f"{describe(stack)}; stop it (Ctrl-C where it runs), or `telesocial up --replace`"
        )
        return 1
    if stack:
        log.up(f"--replace: stopping {describe(stack)}")
        why = stop_stack(stack, endpoints, robot, log, secrets)
        if why:
            log.up(f"error: cannot replace the running stack: {why}")
            return 1

    stop = stop if stop is not None else threading.Event()
    supervisor = Supervisor(
        specs,
        cwd=compose.directory,
        overrides={
            CONNECT_ENV: ",".join(endpoints),
            ROBOT_ENV: robot,
            SECRETS_ENV: NONE if secrets.none else str(secrets.dir.resolve()),
            "PYTHONUNBUFFERED": "1",
        },
        per_service=credentials,
        log=log,
        stop_timeout=stop_timeout,
    )
    got: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        got.append(signum)
        if stop.is_set():
            supervisor.kill_now()
        stop.set()

    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, on_signal)

    router: EmbeddedRouter | None = None
    code = 0
    started = False
    try:
        if not no_router:
            try:
                router = EmbeddedRouter(
                    router_listen, robot, None if secrets.none else secrets, tls_names
                )
            except RouterError as e:
                log.up(f"error: {e}")
                return 1
            log.up(f"zenoh router listening on {router_listen}, token {router.token_key}")
        started = True
        supervisor.start(stop)
        if not specs:
            log.up("no service to run: keeping the router up until stopped (Ctrl-C)")
            while not stop.wait(0.5):
                pass
        elif supervisor.run(stop):
            code = supervisor.exit_code()
            log.up(f"every service has ended; exit code {code}")
        if got:
            log.up(f"got {signal.Signals(got[0]).name}, shutting down")
    finally:
        supervisor.stop()
        if router is not None:
            router.close()
            log.up("router closed")
        if started and specs:
            log.up("summary:")
            for line in supervisor.summary():
                log.up(f"  {line}")
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code


# ----------------------------------------------------------------------- CLI


def _only(values: list[str] | None) -> set[str] | None:
    if values is None:
        return None
    return {name.strip() for v in values for name in v.split(",") if name.strip()}


def add_up_args(parser: argparse.ArgumentParser) -> None:
    """The flags of `telesocial up` (do not add zenoh_config.add_zenoh_args as well)."""
    parser.add_argument(
        "compose",
        nargs="?",
        default=DEFAULT_COMPOSE,
        type=Path,
        help="compose file (default %(default)s)",
    )
    parser.add_argument(
        "--only",
        action="append",
        metavar="A,B",
        help="start only these services (comma-separated, repeatable); no dependencies added",
    )
    parser.add_argument(
        "--router-listen",
        default=DEFAULT_ROUTER,
        metavar="ENDPOINT",
        help="where the embedded router listens (default %(default)s)",
    )
    parser.add_argument(
        "--robot", default=default_robot(), help="key prefix of this robot (default %(default)s)"
    )
    parser.add_argument(
        "--no-router",
        action="store_true",
        help="run no embedded router; the services connect to --connect",
    )
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"with --no-router: the external router (default ${CONNECT_ENV} or {DEFAULT_ROUTER})",
    )
    parser.add_argument(
        "--secrets",
        type=Path,
        default=None,
        metavar="DIR",
        help="users, passwords and TLS files (default $TELESOCIAL_SECRETS, else .secrets "
        "beside the compose file; made on first start)",
    )
    parser.add_argument(
        "--tls-name",
        action="append",
        default=[],
        metavar="HOST",
        help="a name or address clients use for this host, for the router's TLS certificate "
        "when it is first made (this host's names and addresses are in it already)",
    )
    parser.add_argument(
        "--no-auth",
        action="store_true",
        help="an open router on loopback: no users, no access control (debugging, tests)",
    )
    parser.add_argument(
        "--replace",
        action="store_true",
        help="stop a stack of this robot that is already running (this host), then start",
    )
    parser.add_argument(
        "--stop-timeout",
        type=float,
        default=DEFAULT_STOP_TIMEOUT,
        metavar="SECONDS",
        help="how long children get to exit after SIGTERM before SIGKILL (default %(default)s)",
    )


def up_main(ns: argparse.Namespace) -> int:
    """Run `up` from parsed flags (see add_up_args)."""
    if ns.connect and not ns.no_router:
        LogMux([]).up("error: --connect goes with --no-router")
        return 2
    return run_up(
        ns.compose,
        only=_only(ns.only),
        router_listen=ns.router_listen,
        robot=ns.robot,
        no_router=ns.no_router,
        connect=list(ns.connect) if ns.connect else None,
        stop_timeout=ns.stop_timeout,
        replace=ns.replace,
        secrets_dir=ns.secrets,
        auth=not ns.no_auth,
        tls_names=ns.tls_name,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m telesocial.launcher")
    sub = parser.add_subparsers(dest="command", required=True)
    add_up_args(sub.add_parser(UP, help="run the compose services locally"))
    ns = parser.parse_args(argv)
    return up_main(ns)


if __name__ == "__main__":
    sys.exit(main())
