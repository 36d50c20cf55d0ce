#!/usr/bin/env bash
# Sets up .venv (scripts/setup.sh) and runs the whole test suite: lint, then pytest.
# This is the command the README gives and .ci/run calls. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# pytest exits 5 when it collects no test: that is a failure here, as any non-zero exit is.
.venv/bin/python -m pytest -q "$@"
