"""The repo's compose.yaml and Dockerfile, checked structurally (no Docker engine here),
and the compose parser's handling of the format's variants and errors."""

from __future__ import annotations

import argparse
import fnmatch
import importlib.metadata
import importlib.util
import re
import tomllib
from pathlib import Path

import pytest

from telesocial.compose import (
    ComposeError,
    ComposeFile,
    ServiceSpec,
    is_router_image,
    load_compose,
    parse_compose,
    start_order,
)

REPO = Path(__file__).resolve().parents[1]
COMPOSE = REPO / "compose.yaml"
DOCKERFILE = REPO / "Dockerfile"
DOCKERIGNORE = REPO / ".dockerignore"
PYPROJECT = REPO / "pyproject.toml"
ROUTER_PORT = 7447
SHARED_NETWORK = "telesocial"


def repo_compose() -> ComposeFile:
    return load_compose(COMPOSE, environ={})


def router_of(compose: ComposeFile) -> ServiceSpec:
    router = compose.router
    assert router is not None, "compose.yaml has no eclipse/zenoh router service"
    return router


def check_service(
    spec: ServiceSpec, compose: ComposeFile, *, module_must_exist: bool = True
) -> None:
    """What every telesocial service in compose.yaml must look like."""
    router = router_of(compose)
    cmd = spec.command
    assert len(cmd) >= 3 and cmd[0] in ("python", "python3") and cmd[1] == "-m", cmd
    module = cmd[2]
    assert re.fullmatch(r"services\.[a-z_][a-z0-9_]*(\.[a-z_][a-z0-9_]*)*", module), module
    if module_must_exist:
        assert importlib.util.find_spec(module) is not None, f"{spec.name}: no module {module}"
    assert SHARED_NETWORK in spec.networks, f"{spec.name} is not on network {SHARED_NETWORK}"
    assert router.name in spec.depends_on, f"{spec.name} does not depend on {router.name}"
    assert spec.environment.get("TELESOCIAL_CONNECT") == f"tls/{router.name}:{ROUTER_PORT}"
    assert spec.environment.get("TELESOCIAL_SECRETS") == "/secrets"
    assert spec.environment.get("TELESOCIAL_ROBOT")
    assert spec.image == "telesocial:latest"
    assert spec.build is not None and spec.build.context == "."
    assert spec.restart != "no", f"{spec.name} would not come back after a crash"


# ------------------------------------------------------------ the repo's file


def _service_names() -> list[str]:
    return [n for n, s in repo_compose().services.items() if not s.is_router]


def test_compose_parses_with_a_router() -> None:
    compose = repo_compose()
    router = router_of(compose)
    assert router.name == "zenoh"
    assert router.image is not None and router.image.startswith("eclipse/zenoh:")
    assert [s.name for s in compose.services.values() if s.is_router] == [router.name]
    assert any(p.split("/")[0].split(":")[-1] == str(ROUTER_PORT) for p in router.ports), (
        router.ports
    )
    # Its config is the one `telesocial users router-config` writes (tests/test_access.py).
    assert router.command == ["-c", "/secrets/router/router.json5"]
    assert SHARED_NETWORK in router.networks


def test_router_image_matches_installed_zenoh() -> None:
    router = router_of(repo_compose())
    assert router.image is not None
    tag = router.image.rsplit(":", 1)[1]
    assert tag == importlib.metadata.version("eclipse-zenoh")


def test_every_referenced_network_is_declared() -> None:
    compose = repo_compose()
    assert SHARED_NETWORK in compose.networks
    for spec in compose.services.values():
        for net in spec.networks:
            assert net in compose.networks, f"{spec.name} uses undeclared network {net}"


@pytest.mark.parametrize("name", _service_names())
def test_service(name: str) -> None:
    compose = repo_compose()
    check_service(compose.services[name], compose)


def test_the_relevance_trial_compose_file() -> None:
    """compose.relevance.yaml: the same shared part, the approach task with the wizard,
    no policy (the wizard drives), and its sim flags are the sim's own."""
    compose = load_compose(REPO / "compose.relevance.yaml", environ={})
    services = {n: s for n, s in compose.services.items() if not s.is_router}
    assert sorted(services) == ["perception", "recorder", "safety", "sim"]
    for spec in services.values():
        check_service(spec, compose)
    sim = services["sim"].command
    assert sim[sim.index("--task") + 1] == "approach" and "--wizard-rate" in sim
    from services.sim.__main__ import add_args  # the flags parse as the service's own

    parser = argparse.ArgumentParser()
    add_args(parser)
    parser.parse_args(sim[3:])


def test_start_order_puts_the_router_first() -> None:
    compose = repo_compose()
    assert start_order(compose)[0] == router_of(compose).name


def _uncommented_template(text: str) -> tuple[str, int]:
    """compose.yaml with its commented example service uncommented, and its line count."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if re.fullmatch(r"\s*#\s*example:\s*", line))
    indent = lines[start].index("#")
    end = start + 1
    while end < len(lines) and re.match(rf"\s{{{indent}}}#\s{{3,}}\S", lines[end]):
        end += 1
    block = [line[:indent] + line[indent + 2 :] for line in lines[start:end]]
    return "\n".join([*lines[:start], *block, *lines[end:]]), len(block)


def test_commented_template_makes_a_valid_three_line_service() -> None:
    text, n_lines = _uncommented_template(COMPOSE.read_text())
    assert n_lines == 3
    compose = parse_compose(text, environ={})
    assert "example" in compose.services
    check_service(compose.services["example"], compose, module_must_exist=False)
    assert compose.services["example"].command == ["python", "-m", "services.example"]


def test_robot_prefix_comes_from_the_environment() -> None:
    text, _ = _uncommented_template(COMPOSE.read_text())
    compose = parse_compose(text, environ={"TELESOCIAL_ROBOT": "r2"})
    assert compose.services["example"].environment["TELESOCIAL_ROBOT"] == "r2"


# ---------------------------------------------------------------- Dockerfile


def _dockerfile_instructions() -> list[tuple[str, str]]:
    text = DOCKERFILE.read_text().replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), " ".join(rest.split())))
    return out


def _pyproject() -> dict:
    return tomllib.loads(PYPROJECT.read_text())


def _torch_pin() -> str:
    deps = _pyproject()["project"]["dependencies"]
    pins = [d for d in deps if re.match(r"torch\s*==", d)]
    assert len(pins) == 1, deps
    return pins[0].split("==", 1)[1].strip()


def test_dockerfile_base_and_user() -> None:
    ins = _dockerfile_instructions()
    assert ins[0] == ("FROM", "python:3.11-slim")
    users = [arg for word, arg in ins if word == "USER"]
    assert users and users[-1] not in ("root", "0"), "the image must not run as root"
    cmd = [arg for word, arg in ins if word == "CMD"]
    assert cmd and "telesocial.cli" in cmd[-1]


def test_dockerfile_copies_every_package_and_pyproject() -> None:
    copied = " ".join(arg for word, arg in _dockerfile_instructions() if word == "COPY")
    sources = copied.split()
    assert "pyproject.toml" in sources
    if "." in sources[:-1]:
        return  # COPY . . copies everything
    include = _pyproject()["tool"]["setuptools"]["packages"]["find"]["include"]
    packages = [
        p.name
        for p in REPO.iterdir()
        if (p / "__init__.py").is_file() and any(fnmatch.fnmatch(p.name, pat) for pat in include)
    ]
    assert {"telesocial", "schemas", "services"} <= set(packages)
    for pkg in packages:
        assert pkg in sources or f"{pkg}/" in sources, f"Dockerfile does not copy {pkg}/"


def test_dockerfile_installs_the_package_with_cpu_torch_of_pyproject() -> None:
    ins = _dockerfile_instructions()
    runs = [arg for word, arg in ins if word == "RUN"]
    assert any(re.search(r"pip install\b.*--no-cache-dir.*\s\.(\s|$)", r) for r in runs), runs
    for run in runs:
        if "pip install" in run:
            assert "--extra-index-url https://download.pytorch.org/whl/cpu" in run, run
    # ARG NAME=default
    args = dict(arg.split("=", 1) for word, arg in ins if word == "ARG" and "=" in arg)
    pinned = [m.group(1) for run in runs for m in re.finditer(r"torch==([\w.${}]+)", run)]
    assert pinned, "the Dockerfile must pin torch"
    versions = {args.get(v.strip("${}"), v) if v.startswith("$") else v for v in pinned}
    assert versions == {_torch_pin()}


def test_dockerignore_keeps_the_context_small() -> None:
    entries = {line.strip() for line in DOCKERIGNORE.read_text().splitlines()}
    for needed in (".venv", ".git", "recordings"):
        assert needed in entries, needed
    assert any(e.endswith("*.mcap") for e in entries)
    assert any("__pycache__" in e for e in entries)


# ------------------------------------------------------------ compose parser


def _one(text: str, name: str = "svc", **kw: object) -> ServiceSpec:
    return parse_compose(text, **kw).services[name]  # type: ignore[arg-type]


def test_command_string_and_list() -> None:
    as_list = _one("services:\n  svc:\n    command: [python, -m, services.x, --name, 'a b']\n")
    as_str = _one("services:\n  svc:\n    command: python -m services.x --name 'a b'\n")
    assert as_list.command == as_str.command == ["python", "-m", "services.x", "--name", "a b"]


def test_environment_list_and_mapping() -> None:
    mapping = _one(
        "services:\n  svc:\n    command: [x]\n    environment: {A: '1', B: 2, C: true, D: null}\n"
    )
    listed = _one(
        "services:\n  svc:\n    command: [x]\n    environment: [A=1, B=2, C=true, D, E=x=y]\n"
    )
    assert mapping.environment == {"A": "1", "B": "2", "C": "true"}
    assert listed.environment == {"A": "1", "B": "2", "C": "true", "E": "x=y"}


def test_depends_on_list_and_mapping() -> None:
    text = (
        "services:\n"
        "  a: {command: [x]}\n"
        "  b: {command: [x], depends_on: [a]}\n"
        "  c: {command: [x], depends_on: {b: {condition: service_started}}}\n"
    )
    compose = parse_compose(text)
    assert compose.services["b"].depends_on == ["a"]
    assert compose.services["c"].depends_on == ["b"]


@pytest.mark.parametrize(
    ("value", "policy", "retries"),
    [
        ("no", "no", None),  # bare `no` is YAML false
        ("'no'", "no", None),
        ("always", "always", None),
        ("unless-stopped", "unless-stopped", None),
        ("on-failure", "on-failure", None),
        ("on-failure:3", "on-failure", 3),
    ],
)
def test_restart_policies(value: str, policy: str, retries: int | None) -> None:
    svc = _one(f"services:\n  svc:\n    command: [x]\n    restart: {value}\n")
    assert (svc.restart, svc.max_retries) == (policy, retries)


def test_restart_defaults_to_no() -> None:
    assert _one("services:\n  svc:\n    command: [x]\n").restart == "no"


@pytest.mark.parametrize("value", ["sometimes", "always:2", "on-failure:x", "on-failure:-1", "3"])
def test_bad_restart_names_service_and_field(value: str) -> None:
    with pytest.raises(ComposeError) as err:
        parse_compose(f"services:\n  svc:\n    command: [x]\n    restart: '{value}'\n")
    assert (err.value.service, err.value.field) == ("svc", "restart")
    assert "svc" in str(err.value) and "restart" in str(err.value)


def test_missing_command_is_an_error_except_for_the_router() -> None:
    with pytest.raises(ComposeError) as err:
        parse_compose("services:\n  svc:\n    image: telesocial:latest\n")
    assert (err.value.service, err.value.field) == ("svc", "command")
    router = _one("services:\n  zenoh:\n    image: eclipse/zenoh:1.10.2\n", "zenoh")
    assert router.is_router and router.command == []


def test_unknown_dependency_names_service_and_field() -> None:
    with pytest.raises(ComposeError) as err:
        parse_compose("services:\n  svc:\n    command: [x]\n    depends_on: [ghost]\n")
    assert (err.value.service, err.value.field) == ("svc", "depends_on")
    assert "ghost" in str(err.value)


def test_dependency_cycle_is_named() -> None:
    text = (
        "services:\n"
        "  a: {command: [x], depends_on: [c]}\n"
        "  b: {command: [x], depends_on: [a]}\n"
        "  c: {command: [x], depends_on: [b]}\n"
    )
    with pytest.raises(ComposeError) as err:
        parse_compose(text)
    assert err.value.field == "depends_on"
    assert "a -> c -> b -> a" in str(err.value)


def test_self_dependency_is_a_cycle() -> None:
    with pytest.raises(ComposeError, match="cycle"):
        parse_compose("services:\n  a: {command: [x], depends_on: [a]}\n")


def test_start_order_is_topological_and_stable() -> None:
    text = (
        "services:\n"
        "  policy: {command: [x], depends_on: [perception, zenoh]}\n"
        "  perception: {command: [x], depends_on: [zenoh]}\n"
        "  recorder: {command: [x]}\n"
        "  zenoh: {image: 'eclipse/zenoh:1.10.2'}\n"
    )
    compose = parse_compose(text)
    assert start_order(compose) == ["zenoh", "perception", "policy", "recorder"]
    assert start_order(compose, {"policy", "recorder"}) == ["policy", "recorder"]
    with pytest.raises(ComposeError, match="ghost"):
        start_order(compose, {"ghost"})


def test_undeclared_network_is_an_error() -> None:
    with pytest.raises(ComposeError) as err:
        parse_compose("services:\n  svc:\n    command: [x]\n    networks: [nowhere]\n")
    assert (err.value.service, err.value.field) == ("svc", "networks")
    ok = parse_compose(
        "services:\n  svc:\n    command: [x]\n    networks: {net: {}}\nnetworks:\n  net:\n"
    )
    assert ok.services["svc"].networks == ["net"]


@pytest.mark.parametrize(
    ("image", "router"),
    [
        ("eclipse/zenoh", True),
        ("eclipse/zenoh:1.10.2", True),
        ("eclipse/zenoh:latest", True),
        ("docker.io/eclipse/zenoh:1.0.0", True),
        ("eclipse/zenoh@sha256:abcd", True),
        ("eclipse/zenoh-bridge-ros2dds:1.0", False),
        ("telesocial:latest", False),
        ("myregistry:5000/eclipse/zenoh", False),
        (None, False),
    ],
)
def test_router_image_detection(image: str | None, router: bool) -> None:
    assert is_router_image(image) is router


def test_anchor_merge_and_interpolation() -> None:
    text = (
        "x-base: &base\n"
        "  environment: {ROBOT: '${R:-robot}', PRICE: '$$5', HOME_DIR: '${H}'}\n"
        "  restart: always\n"
        "services:\n"
        "  svc:\n"
        "    <<: *base\n"
        "    command: 'echo ${WORD-none}'\n"
    )
    svc = _one(text, environ={"H": "/h"})
    assert svc.environment == {"ROBOT": "robot", "PRICE": "$5", "HOME_DIR": "/h"}
    assert svc.restart == "always"
    assert svc.command == ["echo", "none"]
    assert _one(text, environ={"R": "r2", "WORD": ""}).command == ["echo"]
    assert _one(text, environ={"R": "r2"}).environment["ROBOT"] == "r2"


def test_load_compose_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ComposeError, match="cannot read"):
        load_compose(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("services:\n  svc:\n    restart: always\n")
    with pytest.raises(ComposeError) as err:
        load_compose(bad)
    assert str(bad) in str(err.value) and err.value.service == "svc"
    (tmp_path / "list.yaml").write_text("- a\n- b\n")
    with pytest.raises(ComposeError, match="mapping"):
        load_compose(tmp_path / "list.yaml")


def test_compose_directory_is_the_files(tmp_path: Path) -> None:
    path = tmp_path / "compose.yaml"
    path.write_text("services: {}\n")
    assert load_compose(path).directory == tmp_path.resolve()


def test_the_policy_service_starts_with_a_shipped_artifact_that_loads() -> None:
    """`telesocial up` runs DBSoC: its artifact is in the repo and loads from the files."""
    from services.policy.registry import load_artifact

    spec = next(s for s in repo_compose().services.values() if s.name == "policy")
    cmd = spec.command
    name, artifact = cmd[cmd.index("--policy") + 1], cmd[cmd.index("--artifact") + 1]
    policy = load_artifact(REPO / artifact)
    assert policy.name == name == "dbsoc" and policy.task == "group"
    # The pilot only picks the target, or its fresh commands would beat the policy.
    sim = next(s for s in repo_compose().services.values() if s.name == "sim")
    assert "--pilot-target-only" in sim.command
