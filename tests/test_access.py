"""Access control as data: the grants the topic table gives each role, the router's
rules made from them, the secrets and TLS files, and what a node logs in with."""

from __future__ import annotations

import json
import re
import stat
from pathlib import Path

import pytest

from schemas.topics import ANSWERED_BY, TOPICS
from telesocial.access import (
    HUMAN_ROLES,
    ROLES,
    SERVICE_OF_USER,
    acl_config,
    grants_of,
    may,
    may_outside,
)
from telesocial.router_config import ListenError, check_listeners, router_settings
from telesocial.secrets import DEFAULT_USERS, Secrets, SecretsError
from telesocial.zenoh_config import ZenohArgs, refusal
from tests.helpers import free_port

DESIGN_MD = Path(__file__).resolve().parents[1] / "docs" / "DESIGN.md"


def putters(name: str) -> set[str]:
    return {r for r in ROLES if may(r, "put", name)}


def test_the_issue_s_rules_hold() -> None:
    assert putters("base/cmd_vel") == {"safety"}
    assert putters("base/odom") == putters("sensors/laser") == {"sim", "ros2", "replay"}
    assert putters("sensors/rgbd") == putters("sim/truth") == {"sim", "replay"}
    # Nothing that steers the robot comes from the bridge or the replay tool.
    for name in ("pilot/cmd_vel", "pilot/target", "policy/cmd_vel", "safety/estop"):
        assert not putters(name) & {"ros2", "replay", "monitor", "visitor"}, name
    for name in ("policy/cmd_vel", "policy/shadow/cmd_vel", "policy/status"):
        assert putters(name) == {"policy"}
    assert putters("perception/tracks") == {"perception"}
    assert putters("safety/status") == {"safety"}
    assert putters("safety/estop") == {"operator"}
    assert "operator" in putters("pilot/cmd_vel") and "visitor" not in putters("pilot/cmd_vel")
    assert putters("trial/feedback") >= {"operator", "visitor"}
    for queryable in ANSWERED_BY:
        assert {r for r in ROLES if may(r, "query", queryable)} == {"operator"}
        assert {r for r in ROLES if may(r, "answer", queryable)} == {ANSWERED_BY[queryable]}
    for role in ("visitor", "monitor"):
        assert all(may(role, "sub", name) for name in TOPICS)
    assert not any(may("monitor", "put", name) for name in TOPICS)
    assert not any(may(None, op, "base/cmd_vel") for op in ("put", "sub", "query"))


def test_a_service_reads_only_what_it_subscribes() -> None:
    assert not may("policy", "sub", "sim/truth")  # the policy never sees the simulator's truth
    assert not may("perception", "sub", "sim/truth")
    assert may("perception", "sub", "sensors/laser") and not may(
        "perception", "sub", "base/cmd_vel"
    )
    assert may("sim", "sub", "base/cmd_vel") and not may("sim", "sub", "policy/cmd_vel")


def test_only_a_service_is_alive_and_only_as_itself() -> None:
    """Per user, not per role: a second user of the monitor role is not the Foxglove
    service, and a user named after a service but of another role is not that service."""
    for role in ROLES:
        assert not any(may(role, "token", f"alive/{s}/h:1") for s in SERVICE_OF_USER)
        assert may(role, "watch", "alive/sim/h:1")
    for user, role in SERVICE_OF_USER.items():
        for service in SERVICE_OF_USER:
            assert may(role, "token", f"alive/{service}/h:1", user=user) == (service == user)
            stats = f"node/{service}/stats"
            assert may(role, "answer", stats, user=user) == (service == user)
    assert not may("monitor", "token", "alive/foxglove/h:999999", user="ana")
    assert not may("visitor", "token", "alive/foxglove/h:1", user="foxglove")  # wrong role


def test_ros2_keys_belong_to_the_bridge_and_the_robot_side_only() -> None:
    cmd_vel = "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45"
    scan = "0/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c1"
    assert {r for r in ROLES if may_outside(r, "put", cmd_vel, domain=0)} == {"ros2"}
    assert {r for r in ROLES if may_outside(r, "sub", cmd_vel, domain=0)} == {"sim"}
    assert {r for r in ROLES if may_outside(r, "put", scan, domain=0)} == {"sim"}
    assert {r for r in ROLES if may_outside(r, "sub", scan, domain=0)} == {"ros2"}
    assert not any(may_outside(r, "put", cmd_vel.replace("0/", "1/", 1), 0) for r in ROLES)
    assert not any(may_outside(r, "put", "0/rosout/x", domain=0) for r in ROLES)


def test_unknown_role_is_an_error() -> None:
    with pytest.raises(ValueError, match="unknown role"):
        grants_of("admin")
    with pytest.raises(ValueError, match="unknown role"):
        acl_config("robot", {"ana": "admin"})


def test_acl_is_deny_by_default_with_one_subject_per_user() -> None:
    acl = acl_config("r1", {"ana": "visitor", "sim": "sim", "bob": "visitor", "ros2": "ros2"})
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert {s["id"]: s["usernames"] for s in acl["subjects"]} == {
        "user:ana": ["ana"],
        "user:bob": ["bob"],
        "user:ros2": ["ros2"],
        "user:sim": ["sim"],
    }
    assert all(r["permission"] == "allow" for r in acl["rules"])
    robot_rules = [r for r in acl["rules"] if ":ros2-domain-" not in r["id"]]
    assert all(k.startswith("r1/") for r in robot_rules for k in r["key_exprs"])
    # Outside the robot, only the bridge's and the robot side's rules, on one ROS 2 domain.
    outside = {k for r in acl["rules"] if r not in robot_rules for k in r["key_exprs"]}
    assert outside == {"0/**", "0/cmd_vel/**", "0/scan/**", "0/odom/**", "@ros2_lv/0/**"}
    assert {r["id"].split(":")[0] for r in acl["rules"] if r not in robot_rules} == {"sim", "ros2"}
    ids = {r["id"] for r in acl["rules"]}
    assert all(set(p["rules"]) <= ids for p in acl["policies"])
    puts = [r for r in acl["rules"] if r["messages"] == ["put"] and r["flows"] == ["ingress"]]
    assert {r["id"].split(":")[0]: r["key_exprs"] for r in puts}["visitor"] == ["r1/trial/feedback"]
    policies = {p["id"]: set(p["rules"]) for p in acl["policies"]}
    # Only the sim user may be alive as the sim; two visitors share every rule.
    assert "user:sim:token:ingress:liveliness_token" in policies["user:sim"]
    assert policies["user:ana"] == policies["user:bob"]
    by_id = {r["id"]: r for r in acl["rules"]}
    ana_tokens = [k for i in policies["user:ana"] if ":token:" in i for k in by_id[i]["key_exprs"]]
    assert ana_tokens and not any("/alive/" in k for k in ana_tokens)  # only `@adv` plumbing


def test_design_md_names_who_puts_and_who_reads_each_topic() -> None:
    text = DESIGN_MD.read_text()
    rows = {
        m[0]: (m[1], m[2])
        for m in re.findall(
            r"^\| `([^`]+)` \|[^|]+\|[^|]+\|[^|]+\|[^|]+\| ([^|]+) \| ([^|]+) \|$", text, flags=re.M
        )
    }
    for name, spec in TOPICS.items():
        put_by, read_by = rows[name]
        assert put_by.strip() == ", ".join(spec.put_by), name
        assert read_by.strip() == (", ".join(spec.read_by) or "—"), name


def test_roles_cover_the_humans_of_the_issue() -> None:
    assert HUMAN_ROLES == ("operator", "visitor", "monitor")


# ---------------------------------------------------------------- secrets


def test_secrets_are_made_once_private_and_rotate(tmp_path: Path) -> None:
    store = Secrets(tmp_path / "s")
    assert store.ensure() and not store.ensure()
    assert stat.S_IMODE(store.dir.stat().st_mode) == 0o700
    assert stat.S_IMODE(store.users_file.stat().st_mode) == 0o600
    users = store.users()
    assert {u.role for u in users.values()} == set(ROLES)
    before = users["operator"].password
    assert store.rotate("operator").password != before
    assert store.add("ana", "visitor").role == "visitor"
    with pytest.raises(SecretsError, match="exists"):
        store.add("ana", "monitor")
    with pytest.raises(SecretsError, match="unknown role"):
        store.add("bob", "admin")
    with pytest.raises(SecretsError, match="no ':'"):
        store.add("a:b", "visitor")
    store.remove("ana")
    assert "ana" not in store.users()
    dictionary = store.write_dictionary()
    assert stat.S_IMODE(dictionary.stat().st_mode) == 0o600
    lines = dictionary.read_text().splitlines()
    assert f"operator:{store.password_of('operator')}" in lines and len(lines) == len(DEFAULT_USERS)


def test_malformed_or_missing_secrets_are_clear_errors(tmp_path: Path) -> None:
    store = Secrets(tmp_path / "s")
    with pytest.raises(SecretsError, match="telesocial up"):
        store.users()
    store.dir.mkdir()
    store.users_file.write_text("{not json")
    with pytest.raises(SecretsError, match="malformed"):
        store.users()
    with pytest.raises(SecretsError, match="none"):
        Secrets("none").ensure()


def test_tls_files_are_made_for_the_host_and_kept(tmp_path: Path) -> None:
    from cryptography import x509

    store = Secrets(tmp_path / "s")
    assert store.ensure_tls(["10.0.0.1", "robot.lab"])
    cert = x509.load_pem_x509_certificate(store.router_cert()[0].read_bytes())
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "robot.lab" in sans.get_values_for_type(x509.DNSName)
    assert {str(ip) for ip in sans.get_values_for_type(x509.IPAddress)} >= {"10.0.0.1"}
    assert stat.S_IMODE(store.router_cert()[1].stat().st_mode) == 0o600
    made = store.ca_file.read_bytes()
    assert not store.ensure_tls(["other"])  # your own (or earlier) files stay
    assert store.ca_file.read_bytes() == made


def test_plain_listeners_off_loopback_are_refused() -> None:
    check_listeners(["tcp/127.0.0.1:7447", "tcp/localhost:7447", "tls/0.0.0.0:7447"])
    for endpoint in ("tcp/0.0.0.0:7447", "tcp/10.1.2.3:7447", "udp/192.168.1.2:7447"):
        with pytest.raises(ListenError, match="must be TLS"):
            check_listeners([endpoint])


def test_the_compose_router_config(tmp_path: Path) -> None:
    """What `telesocial users router-config --paths-as /secrets` writes for compose.yaml."""
    store = Secrets(tmp_path / "s")
    settings = router_settings(["tls/0.0.0.0:7447"], "robot", store, paths_as=Path("/secrets"))
    json.dumps(settings)  # a plain JSON document
    assert settings["mode"] == "router" and settings["scouting"]["multicast"]["enabled"] is False
    assert settings["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    auth = settings["transport"]["auth"]["usrpwd"]["dictionary_file"]
    assert auth == "/secrets/router/usrpwd.txt"
    assert (store.dir / "router/usrpwd.txt").is_file()
    tls = settings["transport"]["link"]["tls"]
    assert tls["listen_certificate"] == "/secrets/tls/router.pem"
    assert all((store.dir / "tls" / Path(p).name).is_file() for p in tls.values())
    assert settings["access_control"]["default_permission"] == "deny"


# ---------------------------------------------------------------- who logs in


def test_credentials_come_from_flags_env_or_the_secrets(tmp_path: Path) -> None:
    store = Secrets(tmp_path / "s")
    store.ensure()
    args = ZenohArgs(secrets=store.dir, user=None, password=None)
    assert args.credentials("safety") == ("safety", store.password_of("safety"))
    assert args.credentials(None) == ("operator", store.password_of("operator"))
    assert args.credentials("relay") is None  # a service with no user of its own
    assert ZenohArgs(secrets=store.dir, user="visitor", password=None).credentials() == (
        "visitor",
        store.password_of("visitor"),
    )
    assert ZenohArgs(secrets=store.dir, user="x", password="p").credentials() == ("x", "p")
    with pytest.raises(SecretsError, match="no password for user 'ghost'"):
        ZenohArgs(secrets=store.dir, user="ghost", password=None).credentials()
    assert ZenohArgs(secrets=Path("none"), user=None, password=None).credentials() is None


def test_refusal_tells_a_refused_login_from_no_router() -> None:
    import socket

    port = free_port()
    assert refusal([f"tcp/127.0.0.1:{port}"], "operator") is None  # nothing listens
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", port))
        listener.listen()
        said = refusal([f"tcp/127.0.0.1:{port}"], "operator")
        assert said is not None and "refused user 'operator'" in said
        said = refusal([f"tcp/127.0.0.1:{port}"], None)
        assert said is not None and "needs a user and password" in said


def test_ensure_adds_the_default_users_an_older_directory_lacks(tmp_path: Path) -> None:
    """A .secrets made before the console existed gets its user; nobody else changes."""
    store = Secrets(tmp_path / "s")
    store.ensure()
    before = store.users()
    store.remove("console")
    assert store.ensure() and not store.ensure()
    after = store.users()
    assert after["console"].role == "operator"
    assert {n: u for n, u in after.items() if n != "console"} == {
        n: u for n, u in before.items() if n != "console"
    }


def test_a_server_certificate_is_signed_by_the_stacks_ca(tmp_path: Path) -> None:
    from cryptography import x509

    store = Secrets(tmp_path / "s")
    cert, key = store.ensure_server_cert("console", ["localhost", "10.0.0.7"])
    assert cert.is_file() and stat.S_IMODE(key.stat().st_mode) == 0o600
    ca = x509.load_pem_x509_certificate(store.ca_file.read_bytes())
    mine = x509.load_pem_x509_certificate(cert.read_bytes())
    mine.verify_directly_issued_by(ca)
    assert store.ensure_server_cert("console", ["other"]) == (cert, key)


def test_an_older_directory_s_bridge_and_replay_users_lose_the_robot_s_role(
    tmp_path: Path,
) -> None:
    """Made before they had roles of their own (role sim): moved, passwords kept."""
    store = Secrets(tmp_path / "s")
    store.ensure()
    for name in ("ros2", "replay"):
        store.remove(name)
        store.add(name, "sim")
    before = store.users()
    assert store.ensure()
    after = store.users()
    for name in ("ros2", "replay"):
        assert after[name].role == name and after[name].password == before[name].password
    assert {n: u for n, u in after.items() if n not in ("ros2", "replay")} == {
        n: u for n, u in before.items() if n not in ("ros2", "replay")
    }
    assert not store.ensure()
