"""Where an output came from: the command line that made it and the source revision.

Datasets (`telesocial collect`) and artifacts (`telesocial train`) record both, so a
shipped model names the exact commands and code that produced it. Every results
file records them too, with the date (`made`, `markdown_block`): a Markdown file
opens with a block a person reads and tests/test_results_provenance.py checks,

    > command: `python -m evaluation.live_parity --tasks group --seeds 0`
    > revision: 5367717e2f1a
    > date: 2026-12-17

and a JSON file has top-level "command", "revision" and "date". A file kept from
an older revision says so in a `> stale:` line (what changed since, and why it
was not made again).
"""

from __future__ import annotations

import datetime as dt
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
    """The source tree's commit (12 hex digits), "-dirty" if a tracked file outside
    results/ differs from it, or "" outside a git checkout.

    results/ is left out of the check: a command that writes a results file (or the
    second of two that do) ran the same code, and its record must say so.
    """

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(repo), *args],
                capture_output=True,
                text=True,
                timeout=5,
                check=False,
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("describe", "--always", "--abbrev=12")
    if not commit:
        return ""
    changed = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results")
    return f"{commit}-dirty" if changed else commit


def made(command: str, revision: str | None = None) -> dict[str, str]:
    """What a results file records of its making: command, source revision, date (UTC).

    `revision`: the one the run started at (a long run's tree may change under it; the
    code that ran is the code at the start). None: the tree's now."""
    return {
        "command": command,
        "revision": revision or source_revision() or "unknown",
        "date": dt.datetime.now(dt.UTC).date().isoformat(),
    }


def markdown_block(record: dict[str, str]) -> str:
    """The provenance block that opens a Markdown results file (after its title)."""
    return (
        f"> command: `{record['command']}`\n"
        f"> revision: {record['revision']}\n"
        f"> date: {record['date']}\n"
    )
