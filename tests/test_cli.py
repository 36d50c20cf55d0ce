"""The `telesocial` command as a user runs it: topics, schemas, echo, top, up + top."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from schemas import MESSAGE_TYPES, Header, Twist, encode
from schemas.topics import TOPICS
from telesocial.monitor import TopModel, render_top
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs
from tests.helpers import LOADED, free_port

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).parent / "fixtures" / "relay_service.py"


def telesocial(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "telesocial.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


def twist(v: float) -> Twist:
    return Twist(header=Header(stamp=time.time()), v=v, omega=0.0, source="pilot")


def test_topics_lists_the_table() -> None:
    out = telesocial("topics").stdout
    assert "perception/tracks" in out and "telesocial.Tracks" in out
    assert "policy/control" in out
    kinds = {
        line.split()[0]: line.split()[2] for line in out.splitlines()[1:] if "telesocial." in line
    }
    assert kinds["pilot/target"] == kinds["clock"] == "state"
    assert kinds["sensors/laser"] == "stream"


def test_light_commands_do_not_import_torch_and_train_has_its_own_flags() -> None:
    # `top` and friends start in well under a second; torch alone costs seconds.
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from telesocial.cli import build_parser; build_parser(); "
            "print('torch' in sys.modules)",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert probe.stdout.strip() == "False", probe.stderr
    helped = telesocial("train", "--help")
    assert helped.returncode == 0 and "--policy" in helped.stdout and "--data" in helped.stdout
    bad = telesocial("train", "--policy", "nope", "--task", "group", "--data", "x", "--out", "y")
    assert bad.returncode != 0 and "known: " in bad.stderr
    assert telesocial("topics", "--bogus").returncode == 2


def test_schemas_exports_one_json_schema_per_type(tmp_path: Path) -> None:
    result = telesocial("schemas", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    files = sorted(tmp_path.glob("*.json"))
    assert [f.stem for f in files] == sorted(MESSAGE_TYPES)
    doc = json.loads((tmp_path / "telesocial.Twist.json").read_text())
    assert doc["$id"] == "telesocial.Twist"


def test_top_model_rates_ages_and_rejections() -> None:
    now = [100.0]
    model = TopModel("r", clock=lambda: now[0])
    good = encode(twist(0.1))
    for i in range(11):
        model.on_sample("r/policy/cmd_vel", good, received=100.0 + 0.1 * i)
    model.on_sample("r/policy/cmd_vel", b"{bad", received=101.0)
    model.on_sample("other/policy/cmd_vel", good, received=101.0)  # another robot: ignored
    model.on_alive("safety", "pc:7", True)
    model.on_node_stats(
        "safety",
        {
            "pid": 7,
            "instance": "pc:7",
            "subscriptions": {"policy/cmd_vel": {"rejected": 2, "dropped": 5}},
        },
    )
    now[0] = 101.5
    snap = model.snapshot()
    topic = snap["topics"]["policy/cmd_vel"]
    assert topic["count"] == 12
    assert topic["rate_hz"] == pytest.approx(11 / 1.5, rel=0.01)
    assert topic["age_s"] == pytest.approx(0.5)
    assert (topic["bad"], topic["rejected"], topic["dropped"]) == (1, 2, 5)
    assert snap["services"]["safety"]["alive"] is True
    assert snap["services"]["safety"]["pid"] == 7
    text = render_top(snap)
    assert "safety" in text and "policy/cmd_vel" in text and "DUPLICATE" not in text
    # A second live instance of safety: both rows flagged, in red on a terminal.
    model.on_alive("safety", "pc:9", True)
    snap = model.snapshot()
    assert snap["services"]["safety"]["duplicate"]
    assert snap["services"]["safety"]["instances"] == ["pc:7", "pc:9"]
    assert render_top(snap).count("DUPLICATE") == 2
    assert "\x1b[1;31mDUPLICATE" in render_top(snap, color=True)
    model.on_alive("safety", "pc:9", False)
    assert not model.snapshot()["services"]["safety"]["duplicate"]


def test_echo_prints_decoded_messages_and_reports_rejections(router: str) -> None:
    args = ZenohArgs(mode="client", connect=[router], robot="testbot")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "telesocial.cli",
            "echo",
            "pilot/cmd_vel",
            "--count",
            "3",
            "--connect",
            router,
            "--robot",
            "testbot",
            "--timeout",
            "20",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        with Node("pilot", args, handle_signals=False, open_timeout=5) as node:
            deadline = time.monotonic() + 20
            sent = 0
            while proc.poll() is None and time.monotonic() < deadline:
                node.session.put("testbot/pilot/cmd_vel", b"{broken")
                node.publish("pilot/cmd_vel", twist(0.25))
                sent += 1
                time.sleep(0.1)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 3
    key, body = lines[0].split(" ", 1)
    assert key == "pilot/cmd_vel" and json.loads(body)["v"] == 0.25
    assert "REJECTED pilot/cmd_vel" in err


def _crowded_model() -> TopModel:
    """Seven services, every table topic, a recorder on `**`: a full stack's top."""
    model = TopModel("r", clock=lambda: 100.0)
    for name in ("perception", "policy", "recorder", "router", "safety", "sim", "console"):
        model.on_alive(name, f"pc:{len(name)}", True)
        stats = {"pid": len(name), "instance": f"pc:{len(name)}", "uptime": 3725.0 + len(name)}
        stats["loops"] = {"control": {"ticks": 123456, "overruns": 3}}
        if name == "recorder":
            stats["subscriptions"] = {"**": {"rejected": 1, "dropped": 4}}
        if name == "safety":  # subscribed to every topic: the silent ones get rows too
            stats["subscriptions"] = {k: {"rejected": 0, "dropped": 0} for k in TOPICS}
        model.on_node_stats(name, stats)
    for i, key in enumerate(TOPICS):
        # A third of the topics silent, the e-stop among them (never pressed).
        if i % 3 and key != "safety/estop":
            model.on_sample(f"r/{key}", b"{}", received=99.5)
    return model


def test_top_fits_an_80_by_24_terminal_and_shows_uptimes() -> None:
    snap = _crowded_model().snapshot()
    assert "**" not in snap["topics"]  # a wildcard subscription is not a topic row
    text = render_top(snap, width=80, height=23)
    lines = text.splitlines()
    assert len(lines) <= 23 and max(len(line) for line in lines) <= 80, text
    assert lines[0].startswith("telesocial top")  # the header stays on screen
    assert "1h02m" in text  # the service's own uptime (3725 s + a little), not top's
    assert "** rej 1 drop 4" in text  # the recorder's wildcard counts, on its line
    assert "silent:" in text  # topics with no messages folded into one line
    wide = render_top(snap, width=120).splitlines()
    assert max(len(line) for line in wide) <= 120 and len(wide) > len(lines)


def test_a_silent_topic_says_when_it_speaks() -> None:
    """An e-stop that was never pressed, a pilot who is not driving: silent by design,
    and the row says when the topic speaks instead of a bare 0 Hz."""
    snap = _crowded_model().snapshot()
    assert snap["topics"]["safety/estop"]["expected"] == "on event"
    text = render_top(snap, width=80)
    estop = next(line for line in text.splitlines() if "safety/estop" in line)
    assert "none yet; on event" in estop and "Hz" not in estop
    folded = render_top(snap, width=200, height=23)
    assert "safety/estop (on event)" in folded


def test_top_in_a_pseudo_terminal_of_80_by_24(router: str) -> None:
    """The live screen in a real pseudo-terminal: every frame within 80 x 24."""
    import fcntl
    import pty
    import re
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    relay = _start_relay(router)
    proc = subprocess.Popen(
        [sys.executable, "-m", "telesocial.cli", "top", "--connect", router]
        + ["--robot", "testbot", "--interval", "0.5"],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    os.close(slave)
    out = b""
    try:
        deadline = time.monotonic() + 20 * LOADED
        while time.monotonic() < deadline and out.count(b"\x1b[2J") < 4:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    out += os.read(master, 65536)
                except OSError:
                    break
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
        relay.terminate()
        relay.wait(timeout=10)
        os.close(master)
    frames = out.decode(errors="replace").split("\x1b[H\x1b[2J")[1:]
    assert len(frames) >= 3, out[-500:]
    plain = re.compile(r"\x1b\[[0-9;]*m")
    for frame in frames[:-1]:  # the last may be cut by the stop
        lines = plain.sub("", frame).replace("\r", "").rstrip("\n").split("\n")
        assert len(lines) <= 24 and max(len(line) for line in lines) <= 80, frame
        assert lines[0].startswith("telesocial top")


def test_bad_inputs_get_one_line_errors_and_the_subcommands_usage(tmp_path: Path) -> None:
    """No tracebacks for a user's mistakes: a path that cannot be written, a file that
    is not a recording, a misspelled flag (whose usage is the subcommand's)."""
    cases = [
        (["collect", "--task", "group", "--steps", "5", "--out", "/proc/nope/x.mcap"], "collect"),
        (["render", str(ROOT / "README.md"), "--out", str(tmp_path / "x.gif")], "render"),
        (
            ["train", "--policy", "gbr", "--task", "group", "--data", str(ROOT / "README.md")]
            + ["--out", str(tmp_path / "a")],
            "train",
        ),
    ]
    for args, name in cases:
        done = telesocial(*args, timeout=60 * LOADED)
        err = done.stderr.strip()
        assert done.returncode != 0 and "Traceback" not in err, err
        assert err.splitlines()[-1].startswith(f"telesocial {name}: "), err
        assert len(err.splitlines()) <= 2, err
    assert "not an MCAP recording" in telesocial(*cases[1][0]).stderr
    for args, usage in (
        (["top", "--bogus"], "telesocial top"),
        (["collect", "--stpes", "3"], "telesocial collect"),
    ):
        done = telesocial(*args)
        assert done.returncode == 2 and done.stderr.startswith(f"usage: {usage} "), done.stderr


def test_no_router_is_said_in_one_line_soon() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    for tool in (["estop"], ["top", "--once", "1"], ["policy", "status"]):
        started = time.monotonic()
        done = telesocial(*tool, "--connect", endpoint, timeout=30 * LOADED)
        took = time.monotonic() - started
        err = done.stderr.strip()
        assert done.returncode == 1, (tool, err)
        assert err == err.splitlines()[0], err  # one line
        assert f"no zenoh router answered at {endpoint}" in err and "--connect" in err
        assert ".rs" not in err and "cargo" not in err
        assert took < 8 * LOADED, took  # 3 s of waiting plus the start of a Python process


def test_echo_into_a_closed_pipe_stops_quietly(router: str) -> None:
    """`telesocial echo ... | head -n 2`: once the reader is gone, echo exits 0 at once,
    with no 'handler failed' error and no traceback."""
    args = ZenohArgs(mode="client", connect=[router], robot="testbot")
    cmd = [sys.executable, "-m", "telesocial.cli", "echo", "pilot/cmd_vel"]
    cmd += ["--connect", router, "--robot", "testbot", "--timeout", "30"]
    shell = f"{' '.join(cmd)} | head -n 2"
    proc = subprocess.Popen(
        ["bash", "-c", f"set -o pipefail; {shell}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        with Node("pilot", args, handle_signals=False, open_timeout=5) as node:
            deadline = time.monotonic() + 30 * LOADED
            while proc.poll() is None and time.monotonic() < deadline:
                node.publish("pilot/cmd_vel", twist(0.5))
                time.sleep(0.05)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err  # pipefail: echo's own exit status
    assert len(out.strip().splitlines()) == 2
    assert "failed" not in err and "Traceback" not in err and "BrokenPipe" not in err, err


def _start_relay(router: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, str(FIXTURE), "--connect", router, "--robot", "testbot"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )


def test_top_shows_live_services_and_topics(router: str) -> None:
    relay = _start_relay(router)
    args = ZenohArgs(mode="client", connect=[router], robot="testbot")
    try:
        with Node("pilot", args, handle_signals=False, open_timeout=5) as node:
            top = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "telesocial.cli",
                    "top",
                    "--once",
                    "3",
                    "--json",
                    "--connect",
                    router,
                    "--robot",
                    "testbot",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                cwd=ROOT,
            )
            deadline = time.monotonic() + 25
            while top.poll() is None and time.monotonic() < deadline:
                node.publish("pilot/cmd_vel", twist(0.1))
                node.session.put("testbot/pilot/cmd_vel", b"\x00garbage")
                time.sleep(0.05)
            out, err = top.communicate(timeout=10)
    finally:
        relay.send_signal(signal.SIGTERM)
        relay.wait(timeout=10)
    assert top.returncode == 0, err
    snap = json.loads(out)
    assert snap["services"]["relay"]["alive"] is True
    assert snap["services"]["pilot"]["alive"] is True
    pilot = snap["topics"]["pilot/cmd_vel"]
    assert pilot["rate_hz"] > 5 and pilot["bad"] > 0
    assert pilot["rejected"] > 0  # the relay's own count, fetched from node/relay/stats
    assert snap["topics"]["policy/cmd_vel"]["count"] > 0  # what the relay republished


def test_up_then_top_lists_the_services_alive_within_5s(tmp_path: Path) -> None:
    """The acceptance path: `telesocial up` a compose file, then `top` from another process."""
    port = free_port()
    compose = tmp_path / "compose.yaml"
    compose.write_text(
        f"""
services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    ports: ["7447:7447"]
  relay-a:
    command: ["python", "{FIXTURE}", "--name", "relay-a"]
    environment: {{TELESOCIAL_CONNECT: "tcp/zenoh:7447", PYTHONPATH: "{ROOT}"}}
    depends_on: [zenoh]
  relay-b:
    command: ["python", "{FIXTURE}", "--name", "relay-b"]
    environment: {{TELESOCIAL_CONNECT: "tcp/zenoh:7447", PYTHONPATH: "{ROOT}"}}
    depends_on: [zenoh]
"""
    )
    endpoint = f"tcp/127.0.0.1:{port}"
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "telesocial.cli",
            "up",
            str(compose),
            "--robot",
            "testbot",
            "--router-listen",
            endpoint,
            "--no-auth",  # the relays are no role of the stack's: an open router
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=ROOT,
    )
    try:
        # Wait for the router to accept connections, then give top 5 s.
        config = ZenohArgs(mode="client", connect=[endpoint], robot="testbot").zenoh_config()
        deadline = time.monotonic() + 20
        while True:
            try:
                zenoh.open(config).close()
                break
            except zenoh.ZError:
                assert time.monotonic() < deadline, "the embedded router never came up"
                time.sleep(0.2)
        started = time.monotonic()
        alive: set[str] = set()
        while time.monotonic() - started < 5.0 * LOADED and not {"relay-a", "relay-b"} <= alive:
            result = telesocial(
                "top", "--once", "0.5", "--json", "--connect", endpoint, "--robot", "testbot"
            )
            assert result.returncode == 0, result.stderr
            services = json.loads(result.stdout)["services"]
            alive = {name for name, svc in services.items() if svc["alive"]}
        assert {"relay-a", "relay-b"} <= alive, alive
        assert "router" in alive
    finally:
        up.send_signal(signal.SIGINT)
        out, _ = up.communicate(timeout=15)
    assert up.returncode in (0, 130), out
    assert "relay-a | relay ready" in out.replace("relay-a  |", "relay-a |")
