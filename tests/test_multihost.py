"""The stack split over three hosts (network namespaces, tests/netns.py), through a
clean link, a lossy and slow one, a partition and a router restart.

    robot     10.24.0.1  router (`up`, no service), `up --only sim,safety,recorder`
    compute   10.24.0.2  `up --only perception,policy`
    operator  10.24.0.3  `telesocial top` / `echo`, and an observer client
    (a switch namespace joins them; the compute port goes through an impairable wire)

One stack serves the module, in file order: the router restart comes last and ends
with the stack stopped and its recording read. Figures are printed (`pytest -s`) and
are in the assertion messages.
"""

from __future__ import annotations

import itertools
import json
import signal
import statistics
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import yaml

from schemas.mcap_io import VIEW_ENCODING, McapReader
from services.safety.config import SafetyConfig
from tests import netns
from tests.helpers import LOADED, wait_for

pytestmark = pytest.mark.timeout(90)

ROBOT = "mhbot"
ROBOT_SERVICES = ("sim", "safety", "recorder")
COMPUTE_SERVICES = ("perception", "policy")
SERVICES = (*ROBOT_SERVICES, *COMPUTE_SERVICES)
WHERE = {**dict.fromkeys(ROBOT_SERVICES, "robot"), **dict.fromkeys(COMPUTE_SERVICES, "compute")}
#: The limiter as the stack runs it (compose.yaml passes no --safety-config).
SAFETY = SafetyConfig()
#: base/cmd_vel's rate (DESIGN: 20 Hz, never silent) and the floor the issue sets.
BASE_HZ = 1.0 / SAFETY.period
MIN_BASE_HZ = 19.0
#: The observer's arrival times lag the stack's own by its pipe and JSON: slack for that.
OBSERVED = 0.1


# ------------------------------------------------------------------ the observer


class Watch:
    """Everything the operator's observer client printed, by kind, with arrival times."""

    def __init__(self, proc: netns.Proc) -> None:
        self.proc = proc
        self._lock = threading.Lock()
        self.by_key: dict[str, list[dict[str, Any]]] = {}
        self.alive: list[dict[str, Any]] = []
        self.probes: list[dict[str, Any]] = []
        proc.listen(self._on)

    def _on(self, _arrival: float, line: str) -> None:
        try:
            record = json.loads(line)
        except ValueError:
            return  # a log line
        with self._lock:
            if "key" in record:
                self.by_key.setdefault(record["key"], []).append(record)
            elif "alive" in record:
                self.alive.append(record)
            elif "probe" in record:
                self.probes.append(record)

    def messages(self, key: str, t0: float = 0.0, t1: float = float("inf")) -> list[dict]:
        with self._lock:
            return [m for m in self.by_key.get(key, []) if t0 <= m["t"] < t1]

    def last(self, key: str, before: float = float("inf")) -> dict[str, Any] | None:
        found = self.messages(key, 0.0, before)
        return found[-1] if found else None

    def first(self, key: str, after: float, where: Callable[[dict], bool] = lambda _m: True):
        return next((m for m in self.messages(key, after) if where(m)), None)

    def rate(self, key: str, t0: float, t1: float) -> float:
        return len(self.messages(key, t0, t1)) / (t1 - t0)

    def probe(self, timeout: float = 10.0) -> dict[str, Any]:
        """A fresh client's view of `<robot>/alive/**`: {service: [instances]} (or None)."""
        with self._lock:
            n = len(self.probes)
        self.proc.send("probe")
        assert wait_for(lambda: len(self.probes) > n, timeout, 0.02), self.proc.tail()
        with self._lock:
            return self.probes[n]


def sim_speed(watch: Watch, t0: float, t1: float) -> float:
    """Sim seconds per wall second over [t0, t1], from the clock's stamps and arrivals."""
    ticks = watch.messages("clock", t0, t1)
    if len(ticks) < 2:
        return 1.0
    return (ticks[-1]["stamp"] - ticks[0]["stamp"]) / (ticks[-1]["t"] - ticks[0]["t"])


def pid_of(instance: str) -> int:
    return int(instance.rpartition(":")[2])


# ------------------------------------------------------------------ the stack


@dataclass
class Stack:
    topology: netns.Topology
    launch: netns.Launch
    recordings: Path
    router: netns.Proc | None = None
    ups: dict[str, netns.Proc] = field(default_factory=dict)
    observer: netns.Proc | None = None
    watch: Watch | None = None

    def procs(self) -> list[netns.Proc]:
        return [p for p in (self.observer, *self.ups.values(), self.router) if p is not None]

    def tails(self) -> str:
        return "\n".join(p.tail(15) for p in self.procs())

    def stop(self) -> None:
        """Services first (their launchers stop them), then the router, then the observer."""
        for proc in [*self.ups.values(), self.router, self.observer]:
            if proc is not None:
                proc.stop(timeout=15)


def stack_compose(folder: Path) -> Path:
    """compose.yaml as it is, the recorder writing to `folder/recordings` (one part)."""
    data = yaml.safe_load((netns.ROOT / "compose.yaml").read_text())
    data["services"]["recorder"]["command"] = [
        *["python", "-m", "services.recorder", "--dir", str(folder / "recordings")],
        *["--name", "multihost", "--rotate-size", "0", "--rotate-seconds", "0"],
    ]
    (folder / "models").symlink_to(netns.ROOT / "models", target_is_directory=True)
    path = folder / "compose.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    why = netns.unavailable()
    if why:
        pytest.skip(why)
    folder = tmp_path_factory.mktemp("multihost")
    compose = stack_compose(folder)
    netns.sweep_stale()
    topology = netns.Topology(netns.tag())
    topology.up()
    launch = netns.Launch(topology, ROBOT, compose, folder / "secrets")
    s = Stack(topology, launch, folder / "recordings")
    try:
        started = time.monotonic()
        s.router = s.launch.router()
        s.router.wait_for(r"up +\| no service to run: keeping the router up.*", timeout=30)
        s.observer = s.launch.observer()
        s.watch = Watch(s.observer)
        s.observer.wait_for(r'\{.*"ready": true\}', timeout=30)
        s.ups["robot"] = s.launch.services("robot", ROBOT_SERVICES)
        s.ups["compute"] = s.launch.services("compute", COMPUTE_SERVICES)
        s.ups["robot"].wait_for(r"sim +\| .*the stack is up, the clock starts", timeout=60)
        # The loop is closed when the base obeys the policy.
        assert wait_for(
            lambda: s.watch.first("base/cmd_vel", started, lambda m: m["src"] == "policy"),
            timeout=30,
            step=0.1,
        ), s.tails()
        print(f"\nmultihost stack up in {time.monotonic() - started:.1f} s")
        yield s
    finally:
        s.stop()
        left = [p for host in netns.ADDRESSES for p in topology.pids(host)]
        topology.down()
        print(f"multihost teardown: namespaces deleted; processes left to kill: {left or 'none'}")


@pytest.fixture
def live(stack: Stack) -> Stack:
    """The module's stack, on a clean link, every service up."""
    assert all(p.running() for p in stack.ups.values()), stack.tails()
    stack.topology.heal()
    return stack


def base_limits_violations(base: list[dict[str, Any]]) -> list[str]:
    """Commands outside the static limits, or changing faster than the ramps allow.

    Consecutive base commands are one tick apart (period, at most max_dt of the
    limiter's time); e-stop, halt and stop-zone hard stops may drop to zero at once.
    """
    cfg, bad = SAFETY, []
    for i, m in enumerate(base):
        v, w = m["v"], m["w"]
        if not (cfg.v_min - 1e-9 <= v <= cfg.v_max + 1e-9) or abs(w) > cfg.omega_max + 1e-9:
            bad.append(f"#{i} out of limits: v={v:.3f} w={w:.3f}")
        if i == 0:
            continue
        p = base[i - 1]
        at_once = {"estop", "hard_stop", "clock_stale", "sim_paused"} & set(m["limits"])
        grows = abs(v) > abs(p["v"]) and v * p["v"] >= 0
        dv = abs(v - p["v"])
        if grows and dv > cfg.accel * cfg.max_dt + 1e-6:
            bad.append(f"#{i} v {p['v']:.3f} -> {v:.3f} faster than accel")
        if not grows and not at_once and dv > cfg.decel * cfg.max_dt + 1e-6:
            bad.append(f"#{i} v {p['v']:.3f} -> {v:.3f} faster than decel")
        if not at_once and abs(w - p["w"]) > cfg.alpha * cfg.max_dt + 1e-6:
            bad.append(f"#{i} w {p['w']:.3f} -> {w:.3f} faster than alpha")
    return bad


def longest_run(items: list[dict[str, Any]], pred: Callable[[dict], bool]) -> int:
    best = run = 0
    for m in items:
        run = run + 1 if pred(m) else 0
        best = max(best, run)
    return best


def counter_delta(status: list[dict[str, Any]], name: str) -> int:
    if len(status) < 2:
        return 0
    return status[-1]["counters"].get(name, 0) - status[0]["counters"].get(name, 0)


# ------------------------------------------------------------------ 1. three hosts


def test_the_stack_runs_across_three_hosts(live: Stack) -> None:
    watch = live.watch
    assert watch is not None
    # Which process runs where: each service's liveliness pid is in its namespace.
    probe = watch.probe()["probe"]
    assert probe and set(SERVICES) | {"router"} <= set(probe), probe
    for service, host in {**WHERE, "router": "robot"}.items():
        pids = {pid_of(i) for i in probe[service]}
        assert len(pids) == 1 and pids <= set(live.topology.pids(host)), (service, host, probe)

    t0 = time.monotonic()
    time.sleep(5.0)
    t1 = time.monotonic()
    rates = {
        k: watch.rate(k, t0, t1) for k in ("base/cmd_vel", "perception/tracks", "policy/cmd_vel")
    }
    base = watch.messages("base/cmd_vel", t0, t1)
    by_policy = sum(m["src"] == "policy" for m in base) / max(len(base), 1)
    figures = (
        f"from the operator over {t1 - t0:.1f} s: base/cmd_vel {rates['base/cmd_vel']:.2f} Hz, "
        f"perception/tracks {rates['perception/tracks']:.2f} Hz, "
        f"policy/cmd_vel {rates['policy/cmd_vel']:.2f} Hz; "
        f"{by_policy:.0%} of base commands from the policy; "
        f"sim speed {sim_speed(watch, t0, t1):.2f}"
    )
    print(figures)
    # The 20 Hz grid, plus at most one tick per fresh policy command (safety ticks when
    # one arrives: services/safety/__main__.py), which the grid's re-phasing mostly absorbs.
    assert MIN_BASE_HZ <= rates["base/cmd_vel"] <= BASE_HZ + rates["policy/cmd_vel"] + 1.0, figures
    assert rates["perception/tracks"] >= 8.0 and rates["policy/cmd_vel"] >= 8.0, figures
    assert by_policy >= 0.9, figures

    # The CLI from the operator's host: top sees every service and the rates; echo decodes.
    top = live.launch.cli("top", "--once", "3", "--json")
    assert top.returncode == 0, top.stderr
    snap = json.loads(top.stdout)
    alive = {name for name, s in snap["services"].items() if s.get("alive")}
    assert set(SERVICES) | {"router"} <= alive, snap["services"]
    topics = snap["topics"]
    for key, floor in (("base/cmd_vel", 18.0), ("perception/tracks", 8.0), ("policy/cmd_vel", 8.0)):
        assert topics[key]["rate_hz"] >= floor, (key, topics[key])
        assert topics[key]["bad"] == 0, (key, topics[key])
    echo = live.launch.cli("echo", "policy/cmd_vel", "--count", "3", "--timeout", "10")
    assert echo.returncode == 0, echo.stderr
    lines = echo.stdout.splitlines()
    assert len(lines) == 3 and all(line.startswith("policy/cmd_vel {") for line in lines), lines
    print(
        f"top from the operator: base/cmd_vel {topics['base/cmd_vel']['rate_hz']} Hz, "
        f"tracks {topics['perception/tracks']['rate_hz']} Hz, "
        f"policy {topics['policy/cmd_vel']['rate_hz']} Hz; echo: {len(lines)} messages"
    )


EXTRA = """services:
  extra:
    command: [python, -c, "print('extra up', flush=True); import time; time.sleep(60)"]
"""


def test_telesocial_up_joins_a_split_stack(live: Stack, tmp_path: Path) -> None:
    """A third host adds a service the stack does not run: nothing to refuse (the
    one-stack check counts only the services an `up --no-router` starts)."""
    compose = tmp_path / "compose.yaml"
    compose.write_text(EXTRA)
    up = live.launch.services("operator", ["extra"], compose=compose)
    try:
        line = up.wait_for(r"extra +\| extra up|up +\| error: (.*)", timeout=30)[0]
    finally:
        up.stop(timeout=10)
    assert line.group(1) is None, up.tail()


# ------------------------------------------------------------------ 2. a bad link


def test_a_slow_lossy_compute_link_keeps_the_base_at_20_hz_within_limits(live: Stack) -> None:
    watch = live.watch
    assert watch is not None
    live.topology.impair(delay=0.050, loss=0.05)
    try:
        time.sleep(2.0)  # TCP finds its new round trip
        t0 = time.monotonic()
        time.sleep(10.0)
        t1 = time.monotonic()
        wire = live.topology.wire.stats() if live.topology.wire else {}
    finally:
        live.topology.heal()
    base = watch.messages("base/cmd_vel", t0, t1)
    policy = watch.messages("policy/cmd_vel", t0, t1)
    earlier = watch.messages("policy/cmd_vel", t0 - 2.0, t1)
    status = watch.messages("safety/status", t0, t1)
    rate = len(base) / (t1 - t0)
    speed = sim_speed(watch, t0, t1)
    stale_ticks = counter_delta(status, "limit_no_command")
    ticks = counter_delta(status, "ticks")
    no_command = [m for m in base if m["src"] != "policy"]
    gaps = [b["t"] - a["t"] for a, b in itertools.pairwise(policy)]
    # Freshness: a base command the policy drove has a policy command behind it no older
    # than fresh_time (in wall seconds at this sim speed, plus what observing adds).
    fresh_wall = SAFETY.fresh_time / speed + OBSERVED
    stale_obeyed = []
    for m in base:
        if m["src"] != "policy":
            continue
        behind = [p["t"] for p in earlier if p["t"] <= m["t"] + OBSERVED]
        if not behind or m["t"] - behind[-1] > fresh_wall:
            stale_obeyed.append(round(m["t"] - behind[-1], 3) if behind else None)
    violations = base_limits_violations(base)
    figures = (
        f"netem-like 50 ms + 5 % loss each way on compute<->robot, {t1 - t0:.1f} s: "
        f"base/cmd_vel {rate:.2f} Hz, policy/cmd_vel {len(policy) / (t1 - t0):.2f} Hz at the "
        f"operator (largest gap {max(gaps, default=0):.3f} s, p50 "
        f"{statistics.median(gaps) if gaps else 0:.3f} s); safety counted {stale_ticks} of "
        f"{ticks} ticks without a fresh command (fresh_time {SAFETY.fresh_time} s), "
        f"{len(no_command)} base commands not from the policy (longest run "
        f"{longest_run(base, lambda m: m['src'] != 'policy')}); sim speed {speed:.2f}; "
        f"wire {wire}"
    )
    print(figures)
    assert rate >= MIN_BASE_HZ, figures
    assert not violations, (violations[:10], figures)
    assert not stale_obeyed, (f"obeyed stale policy commands: {stale_obeyed[:10]}", figures)
    # A base without a fresh command is ramping down, never holding or speeding up.
    for a, b in itertools.pairwise(base):
        if "no_command" in b["limits"]:
            assert abs(b["v"]) <= abs(a["v"]) + 1e-9 and abs(b["w"]) <= abs(a["w"]) + 1e-9, (
                a,
                b,
                figures,
            )
    assert len(policy) / (t1 - t0) >= 5.0, figures  # the loop still runs over the bad link


# ------------------------------------------------------------------ 3. a partition


def test_a_partition_ramps_the_base_to_zero_and_it_recovers_by_itself(live: Stack) -> None:
    watch = live.watch
    assert watch is not None
    cfg = SAFETY
    # Moving, so that the ramp is there to see (the policy drives the group task).
    assert wait_for(
        lambda: (
            (m := watch.last("base/cmd_vel")) is not None and m["src"] == "policy" and m["v"] >= 0.2
        ),
        timeout=30,
        step=0.05,
    ), "the base never drove forward at >= 0.2 m/s"
    cut = time.monotonic()
    live.topology.impair(loss=1.0)
    time.sleep(5.0)
    healed = time.monotonic()
    live.topology.heal()
    assert wait_for(
        lambda: watch.first("base/cmd_vel", healed, lambda m: m["src"] == "policy"),
        timeout=20,
        step=0.05,
    ), "policy commands did not reach the base again within 20 s of the heal"
    before = watch.last("base/cmd_vel", cut)
    assert before is not None
    zero = watch.first("base/cmd_vel", cut, lambda m: m["v"] == 0.0 and m["w"] == 0.0)
    stale = watch.first("base/cmd_vel", cut, lambda m: m["src"] != "policy")
    assert zero is not None and zero["t"] < healed, "the base did not stop during the partition"
    assert stale is not None
    during = watch.messages("base/cmd_vel", zero["t"], healed)
    back = watch.first("base/cmd_vel", healed, lambda m: m["src"] == "policy")
    policy_back = watch.first("policy/cmd_vel", healed)
    assert back is not None and policy_back is not None
    status = watch.messages("safety/status", zero["t"], healed)
    # Zenoh's lease (10 s) outlasts the cut: sessions stay, no token is withdrawn.
    lost = [a["alive"] for a in watch.alive if cut <= a["t"] <= back["t"] and not a["up"]]

    # The bound, from the limiter's own numbers: a command is obeyed for fresh_time after
    # it arrived, then v and w ramp down at decel and alpha; one tick to publish it.
    # For the speed at the cut: until the last command goes stale the base may still
    # ramp towards it, so the ramp down starts from at most the larger of the two.
    worst = cfg.fresh_time + max(cfg.ramp_time, cfg.omega_max / cfg.alpha) + cfg.period
    target = watch.last("policy/cmd_vel", cut)
    assert target is not None
    v_peak = max(abs(before["v"]), min(abs(target["v"]), cfg.v_max))
    w_peak = max(abs(before["w"]), min(abs(target["w"]), cfg.omega_max))
    tight = cfg.fresh_time + max(v_peak / cfg.decel, w_peak / cfg.alpha) + cfg.period
    speed = sim_speed(watch, cut - 2.0, healed)
    to_zero = zero["t"] - cut
    # Sim time, as the limiter counts: the stamps run in clock ticks (period 0.1 s).
    to_zero_sim = zero["stamp"] - before["stamp"]
    recover = back["t"] - healed
    figures = (
        f"partition of compute for {healed - cut:.1f} s "
        f"at v={before['v']:.3f} w={before['w']:.3f}: "
        f"limiter off the policy {stale['t'] - cut:.3f} s after the cut "
        f"({'/'.join(stale['limits'])}), base at zero {to_zero:.3f} s after the cut "
        f"(wall; {to_zero_sim:.2f} s in sim-time stamps), "
        f"bound {tight:.3f} s for that speed, {worst:.3f} s worst case "
        f"(fresh_time {cfg.fresh_time} + max(v_max/decel {cfg.ramp_time:.3f}, "
        f"omega_max/alpha {cfg.omega_max / cfg.alpha:.3f}) + period {cfg.period}); "
        f"policy commands at the base again {recover:.3f} s after the heal "
        f"(policy/cmd_vel seen {policy_back['t'] - healed:.3f} s after); "
        f"base/cmd_vel during the cut {len(during) / max(healed - zero['t'], 1e-9):.2f} Hz; "
        f"safety/status meanwhile {sorted({m['state'] for m in status})} "
        f"{sorted({r for m in status for r in m['reasons']})}; "
        f"sim speed {speed:.2f}; tokens withdrawn meanwhile: {lost or 'none'}"
    )
    print(figures)
    # Wall seconds, with slack for observing and for the limiter's sim-time clock, which
    # holds at one period past a late clock tick (telesocial/clock.py).
    assert to_zero <= worst + OBSERVED * LOADED, figures
    assert to_zero <= tight / speed + OBSERVED * LOADED, figures
    # Stopped and silent of the policy for the rest of the cut, but never silent.
    assert all(m["v"] == 0.0 and m["w"] == 0.0 for m in during), figures
    assert all(m["src"] != "policy" for m in during), figures
    assert len(during) / (healed - zero["t"]) >= MIN_BASE_HZ or healed - zero["t"] < 1.0, figures
    assert status and all("no_command" in s["reasons"] for s in status), status[:3]
    assert recover <= 10.0, figures


# ------------------------------------------------------------------ 4. router restart


def test_a_router_restart_is_survived_by_every_service_and_the_recording(live: Stack) -> None:
    watch = live.watch
    assert watch is not None and live.router is not None
    probe = watch.probe()["probe"]
    assert probe and set(SERVICES) <= set(probe), probe
    before = {s: probe[s] for s in SERVICES}
    started = {host: len(up.matching(r"up +\| started .*")) for host, up in live.ups.items()}

    killed = time.monotonic()
    live.router.stop(signal.SIGKILL, timeout=5)
    old = live.router
    live.router = live.launch.router()
    live.router.wait_for(r"up +\| zenoh router listening on .*", timeout=30)
    listening = time.monotonic()

    # Every service's token again, seen by fresh clients polling from the operator host.
    seen: dict[str, float] = {}
    deadline = listening + 15.0
    after: dict[str, list[str]] = {}
    while time.monotonic() < deadline and len(seen) < len(SERVICES):
        probe = watch.probe()["probe"] or {}
        now = time.monotonic()
        for service in SERVICES:
            if service in probe and service not in seen:
                seen[service] = now - listening
                after[service] = probe[service]
        time.sleep(0.1)
    assert wait_for(
        lambda: watch.first("base/cmd_vel", listening, lambda m: m["src"] == "policy"),
        timeout=15,
        step=0.05,
    ), live.tails()
    base_back = watch.first("base/cmd_vel", listening)
    policy_back = watch.first("base/cmd_vel", listening, lambda m: m["src"] == "policy")
    # The observer's own session reconnected too: when its liveliness watch heard each again.
    heard = {
        a["alive"]: a["t"] - listening
        for a in reversed(watch.alive)
        if a["t"] >= listening and a["up"] and a["alive"] in SERVICES
    }
    figures = (
        f"router killed (-9) and back listening {listening - killed:.2f} s later; tokens back "
        "(a fresh client's liveliness query from the operator host, polled) "
        + ", ".join(f"{s} {seen[s]:.2f} s" for s in SERVICES if s in seen)
        + " after it listened; the observer's watch heard them again after "
        + ", ".join(f"{s} {heard[s]:.2f} s" for s in SERVICES if s in heard)
        + f"; base/cmd_vel at the operator after "
        f"{base_back['t'] - listening:.2f} s, from the policy after "
        f"{policy_back['t'] - listening:.2f} s"
    )
    print(figures)
    assert set(seen) == set(SERVICES), (figures, live.tails())
    assert all(t <= 5.0 for t in seen.values()), figures
    assert after == before, ("a service came back as another process", before, after)
    for host, up in live.ups.items():
        assert len(up.matching(r"up +\| started .*")) == started[host], up.tail()
        assert not up.matching(r"up +\| \w+ exited with .*"), up.tail()
    assert old.proc.returncode == -signal.SIGKILL
    # The base still obeys the one limiter, the same process as before.
    obeyed = live.ups["robot"].matching(r"sim +\| .*sim: obeying the limiter (\S+)")
    assert obeyed and obeyed[-1].group(1) == before["safety"][0], live.ups["robot"].tail()
    assert not live.ups["robot"].matching(r".*second limiter.*"), live.ups["robot"].tail()
    time.sleep(2.0)  # a stretch of the healed stack for the recording

    # The recording: stop the stack, then the file must read to the end, both sides of
    # the outage in it.
    for host in ("compute", "robot"):
        assert live.ups[host].stop(timeout=20) == 0, live.ups[host].tail()
    parts = sorted(live.recordings.glob("multihost-*.mcap"))
    assert len(parts) == 1, parts
    with McapReader(parts[0], errors="raise") as reader:
        summary = reader.summary()
        decoded = sum(1 for _ in reader.iter())  # every record decodes, to the footer
        logged = [m.log_time for m in reader.iter(["base/cmd_vel"])]
        from_compute = [m.log_time for m in reader.iter(["policy/cmd_vel"])]
        assert not reader.truncated
    outage_start, outage_end = killed, listening
    assert logged, summary
    gaps = sorted((b - a, a) for a, b in itertools.pairwise(logged))
    wall_now, mono_now = time.time(), time.monotonic()
    last_before = outage_start - mono_now + wall_now
    first_after = outage_end - mono_now + wall_now
    n_before = sum(t < last_before for t in logged)
    n_after = sum(t > first_after for t in logged)
    compute_after = sum(t > first_after for t in from_compute)
    record = (
        f"recording {parts[0].name}: {summary['message_count']} messages ({decoded} decoded), "
        f"base/cmd_vel {len(logged)} ({n_before} before the kill, {n_after} after the "
        f"router came back), longest gap {gaps[-1][0]:.2f} s; policy/cmd_vel after it came "
        f"back {compute_after}"
    )
    print(record)
    # Every record of a telesocial channel decodes; the viewers' channels (viz/scene,
    # Foxglove protobuf) are views that the readers pass over by design.
    views = sum(
        t["count"] for t in summary["topics"].values() if t["message_encoding"] == VIEW_ENCODING
    )
    assert decoded == summary["message_count"] - views > 0, (record, views)
    assert n_before > 0 and n_after >= BASE_HZ and compute_after > 0, record
    assert gaps[-1][0] <= (outage_end - outage_start) + 5.0, record
