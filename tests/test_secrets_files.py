"""The secrets on disk, treated as ssh treats a private key: open files, symbolic links
and open directories refused in one line; files written through a temporary file no
planted link can redirect; and `telesocial users export`, one host's part of them."""

from __future__ import annotations

import json
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from telesocial import cli, users_cli
from telesocial.secrets import DEFAULT_USERS, HOSTS, Secrets, SecretsError
from telesocial.zenoh_config import ZenohArgs


def mode_of(path: Path) -> int:
    return stat.S_IMODE(path.lstat().st_mode)


def files_under(directory: Path) -> set[str]:
    return {p.relative_to(directory).as_posix() for p in directory.rglob("*") if not p.is_dir()}


@pytest.fixture
def store(tmp_path: Path) -> Secrets:
    """A stack's secrets as `telesocial up` leaves them: users, CA, router certificate."""
    made = Secrets(tmp_path / "s")
    made.ensure()
    made.ensure_tls(["robot.lab"])
    return made


# ------------------------------------------------------------------ refusals


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o606])
def test_an_open_users_json_is_refused_in_one_line(store: Secrets, mode: int) -> None:
    os.chmod(store.users_file, mode)
    with pytest.raises(SecretsError) as refused:
        store.users()
    path = store.users_file
    assert str(refused.value) == (
        f"{path} has mode {mode:04o}: group or others may read or change it; `chmod 600 {path}`"
    )
    os.chmod(store.users_file, 0o600)
    assert "operator" in store.users()  # the fix it names is the whole fix


def test_the_cli_prints_the_refusal_as_one_line(
    store: Secrets, capsys: pytest.CaptureFixture[str]
) -> None:
    os.chmod(store.users_file, 0o644)
    assert cli.main(["users", "list", "--secrets", str(store.dir)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == (
        f"telesocial users: {store.users_file} has mode 0644: group or others may read or "
        f"change it; `chmod 600 {store.users_file}`\n"
    )


def test_an_open_ca_key_is_refused_before_it_signs(store: Secrets) -> None:
    ca_key = store.tls_dir / "ca.key"
    os.chmod(ca_key, 0o644)
    with pytest.raises(SecretsError, match=r"ca\.key has mode 0644: .*`chmod 600 .*ca\.key`"):
        store.ensure_server_cert("console", ["localhost"])
    assert not (store.tls_dir / "console.key").exists()
    assert not (store.tls_dir / "console.pem").exists()


def test_an_open_router_key_is_refused(store: Secrets) -> None:
    key = store.router_cert()[1]
    os.chmod(key, 0o640)
    with pytest.raises(SecretsError, match=r"router\.key has mode 0640"):
        store.ensure_tls(["robot.lab"])


def test_an_open_dictionary_is_refused_not_quietly_replaced(store: Secrets) -> None:
    path = store.write_dictionary()
    os.chmod(path, 0o604)
    with pytest.raises(SecretsError, match=r"usrpwd\.txt has mode 0604"):
        store.write_dictionary()
    assert mode_of(path) == 0o604  # left for the person to look at


def test_a_symlinked_users_json_is_refused(store: Secrets, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere.json"
    store.users_file.rename(elsewhere)  # a private, well-formed file
    store.users_file.symlink_to(elsewhere)
    with pytest.raises(SecretsError) as refused:
        store.users()
    assert str(refused.value).startswith(f"{store.users_file} is a symbolic link")
    assert "\n" not in str(refused.value)
    # Every caller goes through users(): a service's credentials too.
    with pytest.raises(SecretsError, match="symbolic link"):
        ZenohArgs(secrets=store.dir, user=None, password=None).credentials("perception")


def test_a_symlinked_key_is_refused(store: Secrets, tmp_path: Path) -> None:
    ca_key = store.tls_dir / "ca.key"
    elsewhere = tmp_path / "ca.key"
    ca_key.rename(elsewhere)
    ca_key.symlink_to(elsewhere)
    with pytest.raises(SecretsError, match=r"ca\.key is a symbolic link"):
        store.ensure_server_cert("console", ["localhost"])


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o702])
def test_a_directory_others_may_write_is_refused(store: Secrets, mode: int) -> None:
    os.chmod(store.dir, mode)
    with pytest.raises(SecretsError) as refused:
        store.users()
    assert str(refused.value) == (
        f"{store.dir} has mode {mode:04o}: others may write to it and replace the secrets in "
        f"it; `chmod 700 {store.dir}`"
    )
    with pytest.raises(SecretsError, match="others may write"):
        store.ensure()  # nor made or added to


def test_an_open_tls_directory_is_refused(store: Secrets) -> None:
    os.chmod(store.tls_dir, 0o777)
    with pytest.raises(SecretsError, match=r"tls has mode 0777"):
        store.ensure_server_cert("console", ["localhost"])


def test_a_readable_but_unwritable_directory_is_fine(store: Secrets) -> None:
    os.chmod(store.dir, 0o755)  # what `mkdir` gives under umask 022: nobody else writes
    assert "operator" in store.users()


# ------------------------------------------------------------------ writes


@pytest.fixture
def first_candidate(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """Make mkstemp's first choice of name known ("planted"), as an attacker would
    like it to be; the next one is "fresh"."""
    monkeypatch.setattr(tempfile, "_get_candidate_names", lambda: iter(["planted", "fresh"]))
    yield "planted"


def test_a_write_follows_no_planted_link(
    store: Secrets, tmp_path: Path, first_candidate: str
) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("not yours\n")
    planted = [
        store.dir / "users.json.tmp",  # the name the old code used
        store.dir / f".users.json.{first_candidate}.tmp",  # the first name mkstemp tries
    ]
    for link in planted:
        link.symlink_to(victim)
    before = store.users()
    store.rotate("operator")
    assert victim.read_text() == "not yours\n"
    assert all(link.is_symlink() for link in planted)
    assert store.users()["operator"].password != before["operator"].password
    assert mode_of(store.users_file) == 0o600 and not store.users_file.is_symlink()
    # Nothing left behind but the planted links themselves.
    assert {p.name for p in store.dir.iterdir()} == {
        "users.json",
        "tls",
        *(link.name for link in planted),
    }


def test_a_link_at_the_target_is_replaced_not_followed(store: Secrets, tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("not yours\n")
    path = store.dir / "router" / "usrpwd.txt"
    path.parent.mkdir(mode=0o700)
    path.symlink_to(victim)
    with pytest.raises(SecretsError, match="symbolic link"):
        store.write_dictionary()
    assert victim.read_text() == "not yours\n"


def test_a_failed_write_leaves_the_old_file_and_no_temp_file(
    store: Secrets, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = store.users_file.read_bytes()

    def fail(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="No space left"):
        store.rotate("operator")
    assert store.users_file.read_bytes() == before
    assert {p.name for p in store.dir.iterdir()} == {"users.json", "tls"}


def test_certificates_are_public_keys_private_and_no_temp_files(store: Secrets) -> None:
    store.ensure_server_cert("console", ["localhost"])
    modes = {p.name: mode_of(p) for p in store.tls_dir.iterdir()}
    assert modes == {
        "ca.pem": 0o644,
        "ca.key": 0o600,
        "router.pem": 0o644,
        "router.key": 0o600,
        "console.pem": 0o644,
        "console.key": 0o600,
    }
    assert mode_of(store.tls_dir) == 0o700


# ------------------------------------------------------------------ export

EXPECTED_USERS: dict[str, set[str]] = {
    "robot": {"sim", "perception", "policy", "safety", "recorder", "ros2", "launcher"},
    "compute": {"perception", "policy", "launcher"},
    # Its own user, and every person's: it checks their logins (ana is one).
    "console": {"console", "launcher", "operator", "visitor", "monitor", "ana"},
    "foxglove": {"foxglove", "launcher"},
    "ros2": {"ros2", "launcher"},
    "replay": {"replay"},
    "router": set(),  # it logs in as nobody: no users.json
}
EXPECTED_FILES: dict[str, set[str]] = {
    **{host: {"users.json", "tls/ca.pem"} for host in EXPECTED_USERS},
    "console": {"users.json", "tls/ca.pem", "tls/console.pem", "tls/console.key"},
    "router": {
        "tls/ca.pem",
        "tls/router.pem",
        "tls/router.key",
        "router/usrpwd.txt",
        "router/router.json5",
    },
}


@pytest.fixture
def full(store: Secrets, capsys: pytest.CaptureFixture[str]) -> Secrets:
    """The robot's whole directory: a person's user, the console's certificate and
    the compose router's config besides the defaults."""
    store.add("ana", "visitor")
    store.ensure_server_cert("console", ["localhost"])
    argv = ["router-config", "--secrets", str(store.dir), "--paths-as", "/secrets"]
    assert users_cli.main(argv) == 0
    capsys.readouterr()
    return store


def test_the_host_table_names_only_users_the_stack_makes() -> None:
    assert set(EXPECTED_USERS) == set(HOSTS)
    for host, role in HOSTS.items():
        assert set(role.users) | set(role.optional) <= set(DEFAULT_USERS), host


@pytest.mark.parametrize("host", sorted(EXPECTED_USERS))
def test_an_export_holds_exactly_the_host_s_part(full: Secrets, tmp_path: Path, host: str) -> None:
    out = tmp_path / "export"
    full.export(host, out)
    source = full.users()
    assert files_under(out) == EXPECTED_FILES[host]
    exported = Secrets(out)
    if EXPECTED_USERS[host]:
        assert exported.users() == {n: source[n] for n in EXPECTED_USERS[host]}
    # Private: the directory, its folders and every file, the CA's certificate too.
    assert mode_of(out) == 0o700
    assert all(mode_of(d) == 0o700 for d in out.rglob("*") if d.is_dir())
    assert all(mode_of(f) == 0o600 for f in out.rglob("*") if f.is_file())
    # Never the CA's key, nor a router key on a host that runs no router.
    ca_key = (full.tls_dir / "ca.key").read_bytes()
    router_key = full.router_cert()[1].read_bytes()
    for f in out.rglob("*"):
        if f.is_file():
            assert ca_key not in f.read_bytes(), f
            assert host == "router" or router_key not in f.read_bytes(), f
    assert (out / "tls/ca.pem").read_bytes() == full.ca_file.read_bytes()


@pytest.mark.parametrize("host", sorted(set(EXPECTED_USERS) - {"console", "router"}))
def test_no_export_but_the_console_s_and_router_s_holds_a_person_s_password(
    full: Secrets, tmp_path: Path, host: str
) -> None:
    out = tmp_path / "export"
    full.export(host, out)
    people = [full.password_of(n) for n in ("operator", "visitor", "monitor", "ana")]
    for f in out.rglob("*"):
        if f.is_file():
            assert not any(p is not None and p.encode() in f.read_bytes() for p in people), f


def test_the_router_s_export_authenticates_everyone(full: Secrets, tmp_path: Path) -> None:
    out = tmp_path / "router"
    full.export("router", out)
    lines = (out / "router/usrpwd.txt").read_text().splitlines()
    assert sorted(lines) == sorted(f"{u.name}:{u.password}" for u in full.users().values())
    assert (out / "tls/router.key").read_bytes() == full.router_cert()[1].read_bytes()
    config = json.loads((out / "router/router.json5").read_text())
    assert config["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/secrets/router/usrpwd.txt"


@pytest.mark.parametrize("host", ["robot", "compute"])
def test_a_service_logs_in_from_its_host_s_export(full: Secrets, tmp_path: Path, host: str) -> None:
    out = tmp_path / "export"
    full.export(host, out)
    args = ZenohArgs(secrets=out, user=None, password=None)
    assert args.credentials("perception") == ("perception", full.password_of("perception"))
    assert ZenohArgs(secrets=out, user="launcher", password=None).credentials() == (
        "launcher",
        full.password_of("launcher"),
    )
    assert args.ca_file() == out / "tls" / "ca.pem"
    # A CLI tool there is nobody by default: the operator's password is not there.
    with pytest.raises(SecretsError, match="no password for user 'operator'"):
        args.credentials(None)


def test_export_refuses_a_directory_with_files_unless_forced(full: Secrets, tmp_path: Path) -> None:
    out = tmp_path / "export"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    with pytest.raises(SecretsError, match=r"is not empty: .*--force"):
        full.export("compute", out)
    assert files_under(out) == {"notes.txt"}
    lines = full.export("compute", out, force=True)
    assert files_under(out) == {"notes.txt", "users.json", "tls/ca.pem"}
    assert "notes.txt (already there, not part of this export)" in lines
    assert mode_of(out) == 0o700


def test_export_refuses_the_source_unknown_hosts_and_missing_users(
    full: Secrets, tmp_path: Path
) -> None:
    before = full.users_file.read_bytes()
    with pytest.raises(SecretsError, match="is the secrets directory itself"):
        full.export("compute", full.dir, force=True)
    assert full.users_file.read_bytes() == before
    with pytest.raises(SecretsError) as unknown:
        full.export("gpu", tmp_path / "x")
    assert str(unknown.value) == f"unknown host role 'gpu'; host roles: {', '.join(HOSTS)}"
    full.remove("policy")
    with pytest.raises(SecretsError, match=r"no user policy, which a compute host needs"):
        full.export("compute", tmp_path / "y")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_export_needs_the_ca_certificate(tmp_path: Path) -> None:
    bare = Secrets(tmp_path / "s")
    bare.ensure()
    with pytest.raises(SecretsError, match=r"no .*ca\.pem: the router makes its CA"):
        bare.export("compute", tmp_path / "out")


def test_export_from_an_open_directory_is_refused(full: Secrets, tmp_path: Path) -> None:
    os.chmod(full.tls_dir / "console.key", 0o644)
    with pytest.raises(SecretsError, match=r"console\.key has mode 0644"):
        full.export("console", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_the_cli_export_names_users_never_passwords(
    full: Secrets, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "console-host"
    argv = ["export", "--secrets", str(full.dir), "--for", "console", "--out", str(out)]
    assert users_cli.main(argv) == 0
    said = capsys.readouterr()
    printed = said.out + said.err
    assert "console, launcher, ana, monitor, operator, visitor" in printed
    assert not any(u.password in printed for u in full.users().values())
    assert "telesocial up --no-router --secrets DIR" in printed
    # Unknown host role through the whole CLI: one line, exit 1, the valid ones named.
    argv = ["users", "export", "--secrets", str(full.dir), "--for", "gpu", "--out", "z"]
    assert cli.main(argv) == 1
    assert capsys.readouterr().err == (
        f"telesocial users: unknown host role 'gpu'; host roles: {', '.join(HOSTS)}\n"
    )
