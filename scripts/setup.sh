#!/usr/bin/env bash
# Creates .venv (once) and installs telesocial with its test tools into it.
# Idempotent: a second run only re-checks what is installed.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$python" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
# The console's browser tests run Debian's Chromium (`playwright install` downloads are not
# reachable here). Installed only where it is missing, and only where apt can (root, or
# passwordless sudo); elsewhere the tests say how and skip.
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo -n"
  if $sudo true 2>/dev/null; then
    echo "setup: installing chromium (the console's browser tests)"
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y --no-install-recommends chromium >/dev/null \
      || { $sudo apt-get update -qq && DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y \
           --no-install-recommends chromium >/dev/null; } \
      || echo "setup: could not install chromium; the console's browser tests will skip"
  else
    echo "setup: no chromium and no root for apt-get: the console's browser tests will skip"
  fi
fi
echo "setup: $(.venv/bin/python --version), telesocial installed in .venv"
