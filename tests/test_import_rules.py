"""The layering rules, read from the imports (tests/import_graph.py): they stay true.

- services/perception, policy, safety and recorder never import services/sim or
  evaluation: what runs on a robot never loads the simulator;
- no service package imports another; schemas imports nothing of the project;
  the core (telesocial) imports no service and imports evaluation only inside a
  function, where a command runs it;
- no import cycle between project modules, TYPE_CHECKING and function-level
  imports included;
- every exception the project defines derives from TelesocialError.

Two more are checked by running Python: the tracker loads no simulator module,
and `telesocial top --help` loads neither torch nor evaluation.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.import_graph import cycles, edges, exception_roots, rule_violations

ROOT = Path(__file__).resolve().parents[1]


def test_the_layering_rules_hold() -> None:
    assert rule_violations(edges(ROOT)) == []


def test_no_import_cycles() -> None:
    assert cycles(edges(ROOT)) == []


def test_every_project_exception_derives_from_telesocial_error() -> None:
    assert exception_roots(ROOT) == []


def _write(root: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_checks_catch_each_kind_of_break(tmp_path: Path) -> None:
    # A small tree with one of every break: the checks are not vacuous.
    _write(
        tmp_path,
        {
            "schemas/__init__.py": "",
            "schemas/errors.py": "class TelesocialError(Exception): ...\n",
            "schemas/bad.py": "from telesocial import core\n",
            "telesocial/__init__.py": "",
            "telesocial/core.py": "import evaluation.report\nfrom services.policy import x\n",
            "telesocial/cli.py": "def run():\n    import evaluation.report\n",
            "services/__init__.py": "",
            "services/perception/__init__.py": "",
            "services/perception/tracker.py": (
                "from typing import TYPE_CHECKING\n"
                "if TYPE_CHECKING:\n    from services.sim.world import World\n"
            ),
            "services/policy/__init__.py": "",
            "services/policy/x.py": "from ..safety import limiter\n",
            "services/policy/a.py": "def f():\n    from services.policy import b\n",
            "services/policy/b.py": "from services.policy.a import f\n",
            "services/safety/__init__.py": "",
            "services/safety/limiter.py": "class Stale(RuntimeError): ...\n",
            "services/sim/__init__.py": "",
            "services/sim/world.py": "",
            "evaluation/__init__.py": "",
            "evaluation/report.py": "from schemas.errors import TelesocialError\n"
            "class Fine(TelesocialError): ...\nclass Finer(Fine, ValueError): ...\n",
        },
    )
    graph = edges(tmp_path)
    found = "\n".join(rule_violations(graph))
    assert "schemas imports the project: schemas.bad:1" in found
    assert "the core imports evaluation at module level: telesocial.core:1" in found
    assert "telesocial.cli" not in found  # inside a function: allowed
    assert "the core imports a service: telesocial.core:2" in found
    assert "simulator or the evaluation: services.perception.tracker:3" in found
    assert "a service package imports another: services.policy.x:1" in found
    assert cycles(graph) == [["services.policy.a", "services.policy.b"]]
    assert exception_roots(tmp_path) == ["services.safety.limiter:1 Stale"]


def _loaded_after(code: str) -> list[str]:
    probe = (
        "import json, sys\n"
        f"{code}\n"
        "print(json.dumps(sorted(m for m in sys.modules "
        "if m.split('.')[0] in ('torch', 'evaluation', 'services'))))"
    )
    run = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.splitlines()[-1])


def test_the_tracker_loads_no_simulator_module() -> None:
    loaded = _loaded_after("import services.perception.tracker")
    assert "services.perception.tracker" in loaded
    assert [m for m in loaded if m.startswith("services.sim")] == []


def test_top_help_loads_neither_torch_nor_evaluation() -> None:
    code = (
        "from telesocial.cli import main\n"
        "try:\n    main(['top', '--help'])\nexcept SystemExit:\n    pass"
    )
    loaded = _loaded_after(code)
    assert [m for m in loaded if m.split(".")[0] in ("torch", "evaluation")] == []
    # The probe itself sees what a heavy command loads: it is not blind.
    heavy = _loaded_after(code.replace("'top', '--help'", "'collect', '--help'"))
    assert "evaluation.collect" in heavy
