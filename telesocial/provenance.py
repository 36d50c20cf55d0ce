"""Where an output came from: the command line that made it and the source revision.

Datasets (`telesocial collect`) and artifacts (`telesocial train`) record both, so a
shipped model names the exact commands and code that produced it.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

_REPO = Path(__file__).resolve().parent.parent


def command_line(argv: Sequence[str] | None = None, program: str = "telesocial") -> str:
    """`program` and its arguments as a shell would take them (sys.argv[1:] by default)."""
    args = list(sys.argv[1:] if argv is None else argv)
    return shlex.join([program, *args])


def source_revision(repo: Path = _REPO) -> str:
    """`git describe --always --dirty` of the source tree, or "" outside a git checkout."""
    try:
        done = subprocess.run(
            ["git", "-C", str(repo), "describe", "--always", "--dirty", "--abbrev=12"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return done.stdout.strip() if done.returncode == 0 else ""
