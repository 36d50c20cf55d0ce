"""compose.yaml, parsed into typed dataclasses.

One compose file describes the stack for both `docker compose up` (a router
container plus one container per service) and `telesocial up` (an embedded
router plus one local process per service). This module reads the subset of
the compose format that the launcher needs and validates it; fields it does not
use (volumes, healthcheck, ...) are ignored, as compose itself would use them.

Supported:

- `command` as a list or as a string (split like a shell would);
- `environment` as a mapping or as a list of `KEY=VALUE` (a bare `KEY`, or a
  null value, means "take it from the host", which locally is already the case,
  so it is left out);
- `depends_on` as a list or as a mapping (`{zenoh: {condition: ...}}`);
- `restart`: `no`, `always`, `on-failure`, `on-failure:N`, `unless-stopped`;
- `networks` on a service as a list or a mapping; top-level `networks`;
- variable interpolation in values: `$VAR`, `${VAR}`, `${VAR:-default}`,
  `${VAR-default}`, and `$$` for a literal `$`;
- YAML anchors and merge keys (`<<: *service`), and `x-*` extension fields.

A service whose image is `eclipse/zenoh` (any tag, any registry prefix of
docker.io) is the Zenoh router.
"""

from __future__ import annotations

import os
import re
import shlex
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast, get_args

import yaml

from telesocial.errors import TelesocialError

RestartPolicy = Literal["no", "always", "on-failure", "unless-stopped"]
RESTART_POLICIES: tuple[str, ...] = get_args(RestartPolicy)

ROUTER_IMAGE = "eclipse/zenoh"
#: Networks every compose project has without declaring them.
IMPLICIT_NETWORKS = frozenset({"default"})


class ComposeError(TelesocialError, ValueError):
    """A compose file is unreadable or invalid. Names the service and field where it can."""

    def __init__(
        self,
        message: str,
        *,
        service: str | None = None,
        field: str | None = None,
        path: Path | None = None,
    ):
        self.service = service
        self.field = field
        self.path = path
        self.reason = message
        where = [] if path is None else [str(path)]
        if service is not None:
            where.append(f"service {service!r}")
        if field is not None:
            where.append(field)
        super().__init__(f"{': '.join(where)}: {message}" if where else message)


@dataclass(frozen=True)
class BuildSpec:
    """`build:` of a service: a context directory, optionally a Dockerfile and build args."""

    context: str = "."
    dockerfile: str | None = None
    args: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class NetworkSpec:
    name: str
    driver: str | None = None
    external: bool = False


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    command: list[str]
    environment: dict[str, str] = field(default_factory=dict)
    restart: RestartPolicy = "no"
    depends_on: list[str] = field(default_factory=list)
    image: str | None = None
    build: BuildSpec | None = None
    is_router: bool = False
    #: For `on-failure:N`: at most N restarts. None: no limit.
    max_retries: int | None = None
    ports: list[str] = field(default_factory=list)
    networks: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class ComposeFile:
    services: dict[str, ServiceSpec]
    networks: dict[str, NetworkSpec] = field(default_factory=dict)
    #: The file it was read from (None when parsed from a string).
    path: Path | None = None
    #: The compose project name (`name:`), if given.
    name: str | None = None

    @property
    def router(self) -> ServiceSpec | None:
        """The Zenoh router service, if the file has one."""
        return next((s for s in self.services.values() if s.is_router), None)

    @property
    def directory(self) -> Path:
        """Where relative paths of the file resolve: its directory (cwd if parsed from text)."""
        return self.path.parent if self.path is not None else Path.cwd()


# --------------------------------------------------------------------- public


def load_compose(
    path: str | os.PathLike[str], *, environ: Mapping[str, str] | None = None
) -> ComposeFile:
    """Read and validate a compose file. Raises ComposeError (also for a missing file)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ComposeError(f"cannot read it: {e.strerror or e}", path=p) from None
    try:
        return parse_compose(text, path=p.resolve(), environ=environ)
    except ComposeError as e:
        raise ComposeError(e.reason, service=e.service, field=e.field, path=p) from None


def parse_compose(
    text: str, *, path: Path | None = None, environ: Mapping[str, str] | None = None
) -> ComposeFile:
    """Parse and validate compose YAML text. `environ` (default os.environ) feeds ${VAR}."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ComposeError(f"not valid YAML: {e}") from None
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ComposeError("the top level must be a mapping")
    env = os.environ if environ is None else environ

    raw_networks = doc.get("networks") or {}
    if not isinstance(raw_networks, dict):
        raise ComposeError("must be a mapping of network names", field="networks")
    networks = {str(n): _parse_network(str(n), spec, env) for n, spec in raw_networks.items()}

    raw_services = doc.get("services")
    if raw_services is None:
        raw_services = {}
    if not isinstance(raw_services, dict):
        raise ComposeError("must be a mapping of service names", field="services")
    services: dict[str, ServiceSpec] = {}
    for name, spec in raw_services.items():
        name = str(name)
        services[name] = _parse_service(name, spec, env)

    name = doc.get("name")
    compose = ComposeFile(
        services=services,
        networks=networks,
        path=path,
        name=None if name is None else str(_interpolate(str(name), env, None, "name")),
    )
    validate(compose)
    return compose


def validate(compose: ComposeFile) -> None:
    """Cross-service checks: dependencies exist and have no cycle, networks are declared."""
    for svc in compose.services.values():
        for dep in svc.depends_on:
            if dep not in compose.services:
                raise ComposeError(
                    f"unknown service {dep!r} (known: {', '.join(compose.services)})",
                    service=svc.name,
                    field="depends_on",
                )
        for net in svc.networks:
            if net not in compose.networks and net not in IMPLICIT_NETWORKS:
                declared = ", ".join(compose.networks) or "none"
                raise ComposeError(
                    f"network {net!r} is not declared at the top level (declared: {declared})",
                    service=svc.name,
                    field="networks",
                )
    start_order(compose)  # raises on a cycle


def start_order(compose: ComposeFile, only: set[str] | None = None) -> list[str]:
    """Service names, every one after the services it depends on; file order among equals.

    With `only`, the order of just those services (their dependencies are not
    added). A dependency cycle raises ComposeError naming the cycle.
    """
    services = compose.services
    order: list[str] = []
    state: dict[str, int] = {}  # 1: visiting, 2: done

    def visit(name: str, path: list[str]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            cycle = [*path[path.index(name) :], name]
            raise ComposeError(
                f"dependency cycle {' -> '.join(cycle)}", service=name, field="depends_on"
            )
        state[name] = 1
        for dep in services[name].depends_on:
            if dep in services:
                visit(dep, [*path, name])
        state[name] = 2
        order.append(name)

    for name in services:
        visit(name, [])
    if only is not None:
        unknown = sorted(only - services.keys())
        if unknown:
            raise ComposeError(
                f"unknown service(s) {', '.join(unknown)} (known: {', '.join(services)})"
            )
        order = [n for n in order if n in only]
    return order


def is_router_image(image: str | None) -> bool:
    """Whether an image reference names eclipse/zenoh, whatever the tag or digest."""
    if not image:
        return False
    ref = image.split("@", 1)[0]
    last = ref.rsplit("/", 1)
    if ":" in last[-1]:
        ref = ref[: ref.rfind(":")]
    for prefix in ("docker.io/", "index.docker.io/", "registry-1.docker.io/"):
        if ref.startswith(prefix):
            ref = ref[len(prefix) :]
    return ref == ROUTER_IMAGE


# -------------------------------------------------------------------- parsing

_VAR = re.compile(r"\$(?:(?P<escaped>\$)|(?P<plain>[A-Za-z_][A-Za-z0-9_]*)|\{(?P<braced>[^}]*)\})")
_BRACED = re.compile(r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:-|-|:\?|\?)(?P<arg>.*))?$", re.S)


def _interpolate(value: str, env: Mapping[str, str], service: str | None, fld: str) -> str:
    def sub(m: re.Match[str]) -> str:
        if m.group("escaped"):
            return "$"
        if m.group("plain"):
            return env.get(m.group("plain"), "")
        inner = m.group("braced")
        b = _BRACED.match(inner)
        if b is None:
            raise ComposeError(f"invalid interpolation ${{{inner}}}", service=service, field=fld)
        name, op, arg = b.group("name"), b.group("op"), b.group("arg") or ""
        current = env.get(name)
        if op == ":-":
            return current if current else arg
        if op == "-":
            return arg if current is None else current
        if op in (":?", "?") and (current is None or (op == ":?" and not current)):
            raise ComposeError(
                f"variable {name} is required: {arg or 'not set'}", service=service, field=fld
            )
        return current or ""

    return _VAR.sub(sub, value)


def _scalar(value: Any, env: Mapping[str, str], service: str | None, fld: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return str(value)
    if isinstance(value, str):
        return _interpolate(value, env, service, fld)
    raise ComposeError(f"expected a string, got {type(value).__name__}", service=service, field=fld)


def _str_list(value: Any, env: Mapping[str, str], service: str, fld: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str | int | float | bool):
        return [_scalar(value, env, service, fld)]
    if not isinstance(value, list):
        raise ComposeError(
            f"expected a list, got {type(value).__name__}", service=service, field=fld
        )
    return [_scalar(v, env, service, f"{fld}[{i}]") for i, v in enumerate(value)]


def _parse_network(name: str, spec: Any, env: Mapping[str, str]) -> NetworkSpec:
    if spec is None:
        return NetworkSpec(name=name)
    if not isinstance(spec, dict):
        raise ComposeError("must be a mapping or empty", field=f"networks.{name}")
    driver = spec.get("driver")
    return NetworkSpec(
        name=name,
        driver=None if driver is None else _scalar(driver, env, None, f"networks.{name}.driver"),
        external=bool(spec.get("external", False)),
    )


def _parse_command(value: Any, env: Mapping[str, str], service: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        try:
            return shlex.split(_interpolate(value, env, service, "command"))
        except ValueError as e:
            raise ComposeError(
                f"cannot split {value!r}: {e}", service=service, field="command"
            ) from None
    return _str_list(value, env, service, "command")


def _parse_environment(value: Any, env: Mapping[str, str], service: str) -> dict[str, str]:
    out: dict[str, str] = {}
    if value is None:
        return out
    if isinstance(value, dict):
        for k, v in value.items():
            if v is None:
                continue  # "from the host": os.environ already is
            out[str(k)] = _scalar(v, env, service, f"environment.{k}")
        return out
    if isinstance(value, list):
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise ComposeError(
                    f"expected KEY=VALUE, got {item!r}", service=service, field=f"environment[{i}]"
                )
            k, sep, v = item.partition("=")
            if not k:
                raise ComposeError(
                    f"expected KEY=VALUE, got {item!r}", service=service, field=f"environment[{i}]"
                )
            if sep:
                out[k] = _interpolate(v, env, service, f"environment.{k}")
        return out
    raise ComposeError(
        f"expected a mapping or a list of KEY=VALUE, got {type(value).__name__}",
        service=service,
        field="environment",
    )


def _parse_depends_on(value: Any, service: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        return [value]
    if isinstance(value, list):
        if not all(isinstance(v, str) for v in value):
            raise ComposeError(
                "expected a list of service names", service=service, field="depends_on"
            )
        return list(value)
    if isinstance(value, dict):
        return [str(k) for k in value]
    raise ComposeError(
        f"expected a list or a mapping, got {type(value).__name__}",
        service=service,
        field="depends_on",
    )


_UNKNOWN_RESTART = (
    "unknown restart policy {value!r} (known: no, always, on-failure[:N], unless-stopped)"
)


def _parse_restart(value: Any, service: str) -> tuple[RestartPolicy, int | None]:
    if value is None or value is False:  # YAML 1.1 reads a bare `no` as false
        return "no", None
    if not isinstance(value, str):
        raise ComposeError(_UNKNOWN_RESTART.format(value=value), service=service, field="restart")
    policy, sep, count = value.strip().partition(":")
    if policy not in RESTART_POLICIES or (sep and policy != "on-failure"):
        raise ComposeError(_UNKNOWN_RESTART.format(value=value), service=service, field="restart")
    retries: int | None = None
    if sep:
        try:
            retries = int(count)
        except ValueError:
            retries = -1
        if retries < 0:
            raise ComposeError(
                f"on-failure:N needs a whole number N >= 0, got {value!r}",
                service=service,
                field="restart",
            )
    return cast(RestartPolicy, policy), retries


def _parse_build(value: Any, env: Mapping[str, str], service: str) -> BuildSpec | None:
    if value is None:
        return None
    if isinstance(value, str):
        return BuildSpec(context=_interpolate(value, env, service, "build"))
    if isinstance(value, dict):
        args = value.get("args") or {}
        if isinstance(args, list):
            args = dict(a.partition("=")[::2] for a in args if isinstance(a, str))
        if not isinstance(args, dict):
            raise ComposeError("expected a mapping or a list", service=service, field="build.args")
        dockerfile = value.get("dockerfile")
        return BuildSpec(
            context=_scalar(value.get("context", "."), env, service, "build.context"),
            dockerfile=None
            if dockerfile is None
            else _scalar(dockerfile, env, service, "build.dockerfile"),
            args={
                str(k): _scalar(v, env, service, f"build.args.{k}")
                for k, v in args.items()
                if v is not None
            },
        )
    raise ComposeError(
        f"expected a path or a mapping, got {type(value).__name__}", service=service, field="build"
    )


def _parse_ports(value: Any, env: Mapping[str, str], service: str) -> list[str]:
    if value is None:
        return []
    if not isinstance(value, list):
        raise ComposeError("expected a list", service=service, field="ports")
    out: list[str] = []
    for i, p in enumerate(value):
        if isinstance(p, dict):  # long syntax
            target = p.get("target")
            if target is None:
                raise ComposeError("long syntax needs target", service=service, field=f"ports[{i}]")
            published = p.get("published")
            text = f"{published}:{target}" if published is not None else str(target)
            if p.get("protocol"):
                text += f"/{p['protocol']}"
            out.append(text)
        else:
            out.append(_scalar(p, env, service, f"ports[{i}]"))
    return out


def _parse_service_networks(value: Any, service: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, list):
        return [str(v) for v in value]
    if isinstance(value, dict):
        return [str(k) for k in value]
    raise ComposeError("expected a list or a mapping", service=service, field="networks")


def _parse_service(name: str, spec: Any, env: Mapping[str, str]) -> ServiceSpec:
    if spec is None:
        spec = {}
    if not isinstance(spec, dict):
        raise ComposeError(f"expected a mapping, got {type(spec).__name__}", service=name)
    image = spec.get("image")
    image = None if image is None else _scalar(image, env, name, "image")
    is_router = is_router_image(image)
    command = _parse_command(spec.get("command"), env, name)
    if not command and not is_router:
        raise ComposeError(
            "missing (every service but the eclipse/zenoh router needs one)",
            service=name,
            field="command",
        )
    restart, retries = _parse_restart(spec.get("restart"), name)
    return ServiceSpec(
        name=name,
        command=command,
        environment=_parse_environment(spec.get("environment"), env, name),
        restart=restart,
        depends_on=_parse_depends_on(spec.get("depends_on"), name),
        image=image,
        build=_parse_build(spec.get("build"), env, name),
        is_router=is_router,
        max_retries=retries,
        ports=_parse_ports(spec.get("ports"), env, name),
        networks=_parse_service_networks(spec.get("networks"), name),
    )
