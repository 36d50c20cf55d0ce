"""Access control on the whole stack, judged where it matters: on the robot.

`telesocial up` (authenticated, access control on) with the sim driving. The
operator holds the e-stop; then everyone who must not drive the base forges
the limiter's own `base/cmd_vel` (its instance id, so the sim would obey it)
at 50 Hz: the base stays at rest. The same forgery by a second user of the
safety role moves it — the attack is real, the router is what stops it. The
monitor and the visitor cannot reset the e-stop or swap the policy; the
operator can. The CLI says why where Zenoh says nothing.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from schemas.codec import decode, encode
from schemas.messages import Odometry, PolicyStatus, SafetyStatus, Twist
from telesocial.access import ROLES
from telesocial.secrets import Secrets
from tests.access_probe import REPO, interrupt, session
from tests.helpers import free_port, wait_for

ROBOT = "aclive"
pytestmark = pytest.mark.timeout(240)


class Stack:
    def __init__(self, secrets: Path) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.secrets = Secrets(secrets)
        self.secrets.ensure()
        for role in ROLES:
            self.secrets.add(f"probe-{role}", role)
        env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
        self.log = secrets.parent / "up.log"
        self._log = self.log.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "telesocial.cli", "up", "--robot", ROBOT]
            + ["--secrets", str(secrets), "--router-listen", self.endpoint],
            cwd=REPO,
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.sessions: dict[str, zenoh.Session] = {}

    def as_user(self, name: str) -> zenoh.Session:
        if name not in self.sessions:
            password = self.secrets.password_of(name)
            self.sessions[name] = session(self.endpoint, name, password)
        return self.sessions[name]

    def query(self, user: str, name: str, request: dict) -> list[dict]:
        replies = self.as_user(user).get(f"{ROBOT}/{name}", payload=json.dumps(request), timeout=2)
        return [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]

    def cli(self, *args: str) -> subprocess.CompletedProcess[str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
        return subprocess.run(
            [sys.executable, "-m", "telesocial.cli", *args, "--connect", self.endpoint]
            + ["--robot", ROBOT],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
            input="",
        )

    def stop(self) -> None:
        for s in self.sessions.values():
            s.close()
        interrupt(self.proc, timeout=30)
        self._log.close()


class Latest:
    """The newest message of a few topics, as the operator reads them."""

    def __init__(self, stack: Stack) -> None:
        self.odom: list[tuple[float, Odometry]] = []
        self.base: Twist | None = None
        self.safety: SafetyStatus | None = None
        self.policy: PolicyStatus | None = None
        s = stack.as_user("operator")
        self._subs = [
            s.declare_subscriber(f"{ROBOT}/base/odom", self._on_odom),
            s.declare_subscriber(f"{ROBOT}/base/cmd_vel", self._on_base),
            zenoh.ext.declare_advanced_subscriber(
                s,
                f"{ROBOT}/safety/status",
                lambda x: setattr(self, "safety", decode(x.payload.to_bytes(), SafetyStatus)),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            ),
            zenoh.ext.declare_advanced_subscriber(
                s,
                f"{ROBOT}/policy/status",
                lambda x: setattr(self, "policy", decode(x.payload.to_bytes(), PolicyStatus)),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            ),
        ]

    def _on_odom(self, sample: zenoh.Sample) -> None:
        self.odom.append((time.monotonic(), decode(sample.payload.to_bytes(), Odometry)))

    def _on_base(self, sample: zenoh.Sample) -> None:
        self.base = decode(sample.payload.to_bytes(), Twist)

    def travelled(self, since: float) -> float:
        """Metres the base moved since `since` (monotonic), from odometry."""
        poses = [o for t, o in self.odom if t >= since]
        return sum(math.dist((a.x, a.y), (b.x, b.y)) for a, b in itertools.pairwise(poses))


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    import zenoh.ext  # noqa: F401  (Latest's advanced subscribers)

    stack = Stack(tmp_path_factory.mktemp("acl-live") / "secrets")
    try:
        listening = wait_for(lambda: "zenoh router listening" in stack.log.read_text(), timeout=30)
        assert listening, stack.log.read_text()
        up = wait_for(
            lambda: bool(stack.query("operator", "sim/control", {"op": "status"})), timeout=90
        )
        assert up, stack.log.read_text()[-3000:]
        yield stack
    finally:
        stack.stop()


def forge(stack: Stack, user: str, latest: Latest, seconds: float) -> None:
    """Put the limiter's own base command, made to drive at 0.5 m/s, at 50 Hz."""
    assert latest.base is not None
    fake = Twist(
        header=latest.base.header,
        v=0.5,
        omega=0.0,
        source="safety",
        instance=latest.base.instance,
    )
    s = stack.as_user(user) if user != "nobody" else None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if s is not None:
            s.put(f"{ROBOT}/base/cmd_vel", encode(fake))
        time.sleep(0.02)


def test_only_safety_drives_the_base_and_only_the_operator_commands(stack: Stack) -> None:
    latest = Latest(stack)
    assert wait_for(lambda: latest.base is not None and latest.policy is not None, timeout=20)
    assert stack.query("operator", "safety/control", {"op": "estop", "reason": "acl test"})
    assert wait_for(lambda: latest.safety is not None and latest.safety.estop_latched, timeout=5)
    time.sleep(1.5)  # the ramp to zero
    with pytest.raises(zenoh.ZError):
        session(stack.endpoint, None, None)  # no credentials: no session at all

    moved = {}
    # Every user `up` made, and a second user of each role, but those of the limiter's.
    users = sorted(u for u, user in stack.secrets.users().items() if user.role != "safety")
    for user in users:
        since = time.monotonic()
        forge(stack, user, latest, 1.0)
        moved[user] = latest.travelled(since)
    since = time.monotonic()
    forge(stack, "probe-safety", latest, 1.5)
    moved["probe-safety (allowed)"] = latest.travelled(since)
    print(f"\nmetres the base moved under 1 s of forged 0.5 m/s commands, per user: {moved}")
    assert all(m < 0.02 for u, m in moved.items() if "allowed" not in u), moved
    assert moved["probe-safety (allowed)"] > 0.2, moved  # the attack works where allowed

    for user in ("monitor", "visitor"):
        assert stack.query(user, "safety/control", {"op": "reset"}) == []
        assert stack.query(user, "policy/control", {"op": "use", "policy": "hardcoded"}) == []
    time.sleep(1.0)
    assert latest.safety is not None and latest.safety.estop_latched
    assert latest.policy is not None and latest.policy.active == "dbsoc", latest.policy

    # The operator may: swap the policy, release the latch.
    reply = stack.query("operator", "policy/control", {"op": "use", "policy": "hardcoded"})
    assert reply and "error" not in reply[0], reply
    assert wait_for(lambda: latest.policy is not None and latest.policy.active == "hardcoded")
    assert stack.query("operator", "safety/control", {"op": "reset", "reason": "acl test"})
    assert wait_for(lambda: latest.safety is not None and not latest.safety.estop_latched)


def test_the_cli_says_who_may_not(stack: Stack) -> None:
    secrets = ["--secrets", str(stack.secrets.dir)]
    denied = stack.cli("estop", "--reset", "--user", "visitor", *secrets)
    assert denied.returncode == 1 and "may not query safety/control" in denied.stderr
    denied = stack.cli("feedback", "--visitor", "ana", "--user", "monitor", *secrets)
    assert denied.returncode == 1 and "may not publish on trial/feedback" in denied.stderr
    wrong = stack.cli("top", "--once", "1", "--user", "operator", "--password", "nope")
    assert wrong.returncode == 1 and "refused user 'operator'" in wrong.stderr
    anonymous = stack.cli("top", "--once", "1", "--secrets", "none")
    assert anonymous.returncode == 1 and "needs a user and password" in anonymous.stderr
    ok = stack.cli("policy", "status", *secrets)
    assert ok.returncode == 0, ok.stderr
    top = stack.cli("top", "--once", "2", "--json", "--user", "monitor", *secrets)
    assert top.returncode == 0, top.stderr
    alive = {n for n, s in json.loads(top.stdout)["services"].items() if s["alive"]}
    assert {"sim", "perception", "policy", "safety", "recorder"} <= alive, alive


def test_every_stream_still_reaches_the_readers(stack: Stack) -> None:
    """A reading role (as the recorder is) gets every topic the stack publishes."""
    seen: set[str] = set()
    sub = stack.as_user("monitor").declare_subscriber(
        f"{ROBOT}/**", lambda s: seen.add(str(s.key_expr).removeprefix(f"{ROBOT}/"))
    )
    time.sleep(3.0)
    sub.undeclare()
    expected = {"sensors/laser", "sensors/rgbd", "base/odom", "perception/tracks"}
    expected |= {"policy/cmd_vel", "base/cmd_vel", "safety/status", "sim/truth", "clock"}
    assert expected <= seen, expected - seen


class BaseSources:
    """How many base commands came out per source, since `reset`."""

    def __init__(self, stack: Stack) -> None:
        self.counts: dict[str, int] = {}
        self._sub = stack.as_user("monitor").declare_subscriber(
            f"{ROBOT}/base/cmd_vel", self._on_base
        )

    def _on_base(self, sample: zenoh.Sample) -> None:
        source = decode(sample.payload.to_bytes(), Twist).source
        self.counts[source] = self.counts.get(source, 0) + 1

    def reset(self) -> None:
        self.counts = {}

    def close(self) -> None:
        self._sub.undeclare()


def test_nobody_but_the_pilot_s_users_teleops(stack: Stack) -> None:
    """Case 2 of issue 35: with the e-stop released, a `pilot/cmd_vel` (omega 1) put by the
    replay tool, the bridge, a monitor or a visitor gives no base command sourced `pilot`;
    the operator's does (the forgery works where allowed)."""
    latest = Latest(stack)
    assert wait_for(lambda: latest.safety is not None, timeout=10)
    if latest.safety.estop_latched:
        assert stack.query("operator", "safety/control", {"op": "reset", "reason": "acl test"})
    assert wait_for(lambda: latest.safety is not None and not latest.safety.estop_latched)
    assert wait_for(lambda: latest.base is not None, timeout=10)
    sources = BaseSources(stack)
    piloted: dict[str, int] = {}
    users = sorted(stack.secrets.users())
    try:
        for user in [*users, "operator"]:  # the operator again, last: allowed
            s = stack.as_user(user)
            sources.reset()
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                # Stamped as the stack's latest base command: fresh on the stack's clock.
                assert latest.base is not None
                teleop = Twist(header=latest.base.header, v=0.0, omega=1.0, source="pilot")
                s.put(f"{ROBOT}/pilot/cmd_vel", encode(teleop))
                time.sleep(0.05)
            time.sleep(0.3)
            piloted[user] = sources.counts.get("pilot", 0)
    finally:
        sources.close()
    print(f"\nbase commands sourced pilot during 1 s of forged teleop, per user: {piloted}")
    allowed = {u for u in users if stack.secrets.users()[u].role in ("operator", "sim")}
    assert all(n == 0 for u, n in piloted.items() if u not in allowed), piloted
    assert piloted["operator"] > 5, piloted  # the teleop path works for its users


def test_nobody_poses_as_another_user_s_service(stack: Stack) -> None:
    """Case 3: a monitor (and every other user) declaring the Foxglove service's token, or
    the limiter's, is not listed by the operator's liveliness query, nor by `top`."""
    tokens = [
        stack.as_user(user).liveliness().declare_token(f"{ROBOT}/alive/{service}/forged:999999")
        for user in ("monitor", "visitor", "replay", "ros2", "probe-safety", "foxglove")
        for service in ("foxglove", "safety", "sim")
    ]
    try:
        time.sleep(1.0)
        replies = stack.as_user("operator").liveliness().get(f"{ROBOT}/alive/**", timeout=2)
        keys = {str(r.ok.key_expr) for r in replies if r.ok is not None}
        forged = sorted(k for k in keys if k.endswith("/forged:999999"))
        # Only the foxglove user's own token is its: the one forged key that may stand.
        assert forged == [f"{ROBOT}/alive/foxglove/forged:999999"], forged
    finally:
        for token in tokens:
            token.undeclare()


def test_a_replay_onto_the_live_robot_is_refused_or_plays_no_command(
    stack: Stack, tmp_path: Path
) -> None:
    """Case 4: `telesocial replay` of a collected episode (teleop and all) onto the live
    robot refuses; with --onto-live it says so, plays the sensors, and no base command
    comes out sourced `pilot`; --commands with it is refused."""
    from evaluation.collect import collect

    recording = tmp_path / "ep.mcap"
    collect("group", 200, 0, recording, progress=False)
    secrets = ["--secrets", str(stack.secrets.dir), "--speed", "4", "--quiet"]
    refused = stack.cli("replay", str(recording), *secrets)
    assert refused.returncode == 1 and "is live" in refused.stderr, refused.stderr
    both = stack.cli("replay", str(recording), "--onto-live", "--commands", *secrets)
    assert both.returncode == 2 and "never plays commands" in both.stderr, both.stderr

    latest = Latest(stack)
    assert wait_for(lambda: latest.safety is not None, timeout=10)
    if latest.safety.estop_latched:
        assert stack.query("operator", "safety/control", {"op": "reset", "reason": "acl test"})
    sources = BaseSources(stack)
    try:
        played = stack.cli("replay", str(recording), "--onto-live", "--json", *secrets[:2])
        time.sleep(0.5)
        counts = dict(sources.counts)
    finally:
        sources.close()
    assert played.returncode == 0, played.stderr
    assert "ONTO LIVE ROBOT" in played.stderr, played.stderr
    status = json.loads(played.stdout)
    print(f"\nreplay --onto-live: {status['sent']} sent; base commands by source {counts}")
    assert status["sent"] > 0
    assert status["sent_by_topic"].get("sensors/laser", 0) > 0, status
    assert status["sent_by_topic"].get("pilot/cmd_vel", 0) == 0, status
    assert counts.get("pilot", 0) == 0, counts
