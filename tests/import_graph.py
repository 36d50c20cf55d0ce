"""The project's import graph read from the source (ast, nothing executed), and its rules.

Every `import` and `from ... import` counts, wherever it stands: at module level,
inside a function, under `if TYPE_CHECKING:`. `level` tells them apart where a
rule allows a deferred import (the core may import `evaluation` inside a
function, never at module level).
"""

from __future__ import annotations

import ast
import builtins
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

PACKAGES = ("schemas", "telesocial", "services", "evaluation")
#: The service packages: none imports another.
SERVICES = ("perception", "policy", "safety", "recorder", "sim")
#: The services that run on a robot: they never load the simulator or the evaluation.
ROBOT_SERVICES = ("perception", "policy", "safety", "recorder")


@dataclass(frozen=True)
class Edge:
    source: str
    target: str
    line: int
    #: "module": executed on import; "deferred": inside a function or TYPE_CHECKING.
    level: str

    def __str__(self) -> str:
        return f"{self.source}:{self.line} imports {self.target} ({self.level})"


def modules(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every .py of the project's packages."""
    found: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _targets(name: str, is_package: bool, node: ast.Import | ast.ImportFrom) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:
        base = name.split(".") if is_package else name.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        prefix = ".".join([*base, *([node.module] if node.module else [])])
    else:
        prefix = node.module or ""
    # `from a import b` imports a, and a.b too where b is a module.
    return [prefix, *(f"{prefix}.{alias.name}" for alias in node.names)]


class _Visitor(ast.NodeVisitor):
    def __init__(self) -> None:
        self.found: list[tuple[ast.Import | ast.ImportFrom, str]] = []
        self._depth = 0

    def _deferred(self, node: ast.AST) -> None:
        self._depth += 1
        self.generic_visit(node)
        self._depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _deferred

    def visit_If(self, node: ast.If) -> None:
        test = node.test
        checking = (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
            isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
        )
        if checking:
            self._deferred(node)
        else:
            self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        self.found.append((node, "deferred" if self._depth else "module"))

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        self.found.append((node, "deferred" if self._depth else "module"))


def edges(root: Path) -> list[Edge]:
    """Every import of one project module by another."""
    mods = modules(root)
    out: list[Edge] = []
    for name, path in mods.items():
        visitor = _Visitor()
        visitor.visit(ast.parse(path.read_text(), str(path)))
        is_package = path.name == "__init__.py"
        for node, level in visitor.found:
            seen: set[str] = set()
            for target in _targets(name, is_package, node):
                # The longest project module the dotted name starts with.
                while target and target not in mods:
                    target = target.rpartition(".")[0]
                if target and target != name and target not in seen:
                    seen.add(target)
                    out.append(Edge(name, target, node.lineno, level))
    return out


def _service(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "services" and len(parts) > 1 else None


def rule_violations(graph: Iterable[Edge]) -> list[str]:
    """What breaks the layering rules (tests/test_import_rules.py lists them)."""
    bad: list[str] = []
    for edge in graph:
        src, dst = _service(edge.source), _service(edge.target)
        if src in ROBOT_SERVICES and (dst == "sim" or edge.target.startswith("evaluation")):
            bad.append(f"a robot service loads the simulator or the evaluation: {edge}")
        elif src and dst and src != dst:
            bad.append(f"a service package imports another: {edge}")
        if edge.source.startswith("schemas") and not edge.target.startswith("schemas"):
            bad.append(f"schemas imports the project: {edge}")
        if edge.source.startswith("telesocial"):
            if edge.target.startswith("evaluation") and edge.level == "module":
                bad.append(f"the core imports evaluation at module level: {edge}")
            if edge.target.startswith("services"):
                bad.append(f"the core imports a service: {edge}")
    return bad


def cycles(graph: Iterable[Edge]) -> list[list[str]]:
    """Every strongly connected set of more than one module (Tarjan), each sorted."""
    adjacency: dict[str, set[str]] = {}
    for edge in graph:
        adjacency.setdefault(edge.source, set()).add(edge.target)
        adjacency.setdefault(edge.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(adjacency[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(adjacency):
        if v not in index:
            visit(v)
    return found


def exception_roots(root: Path, base: str = "TelesocialError") -> list[str]:
    """Exception classes of the project that do not derive from `base`."""
    builtin = {
        name
        for name, value in vars(builtins).items()
        if isinstance(value, type) and issubclass(value, BaseException)
    }
    classes: dict[str, tuple[list[str], str]] = {}
    for name, path in modules(root).items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ClassDef):
                bases = [
                    b.id if isinstance(b, ast.Name) else b.attr
                    for b in node.bases
                    if isinstance(b, ast.Name | ast.Attribute)
                ]
                classes[node.name] = (bases, f"{name}:{node.lineno} {node.name}")
    derived = {base}
    grew = True
    while grew:
        grew = False
        for cls, (bases, _) in classes.items():
            if cls not in derived and any(b in derived for b in bases):
                derived.add(cls)
                grew = True
    exceptions = {base} | builtin
    grew = True
    while grew:  # every class that is an exception at all, through project bases too
        grew = False
        for cls, (bases, _) in classes.items():
            if cls not in exceptions and any(b in exceptions for b in bases):
                exceptions.add(cls)
                grew = True
    return sorted(
        where for cls, (_, where) in classes.items() if cls in exceptions and cls not in derived
    )
