"""Every committed results file says how it was made: command, revision and date.

The convention (telesocial/provenance.py): a Markdown file carries, in its first
lines, `> command: ...`, `> revision: ...` and `> date: YYYY-MM-DD` (and
`> stale: ...` when it holds for an older revision than the code beside it); a
JSON file has top-level "command", "revision" and "date"; an image is named in a
Markdown file of its folder that carries the block.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMAND = re.compile(r"^> command: `[^`]+`", re.MULTILINE)
REVISION = re.compile(r"^> revision: [0-9a-f]{7,40}\b", re.MULTILINE)
DATE = re.compile(r"^> date: \d{4}-\d{2}-\d{2}$", re.MULTILINE)
HEAD_LINES = 20


def results_files(root: Path) -> list[Path]:
    """The committed files under results/ (every file where git is not there)."""
    listed = subprocess.run(
        ["git", "-C", str(root), "ls-files", "results"], capture_output=True, text=True
    )
    if listed.returncode == 0 and listed.stdout.strip():
        return [root / line for line in listed.stdout.splitlines()]
    return sorted(p for p in (root / "results").rglob("*") if p.is_file())


def _md_ok(text: str) -> bool:
    head = "\n".join(text.splitlines()[:HEAD_LINES])
    return all(p.search(head) for p in (COMMAND, REVISION, DATE))


def problems(files: list[Path]) -> list[str]:
    """What is missing, file by file."""
    bad: list[str] = []
    for path in files:
        if path.suffix == ".md":
            if not _md_ok(path.read_text()):
                bad.append(f"{path}: no command/revision/date block in its first lines")
        elif path.suffix == ".json":
            data = json.loads(path.read_text())
            fields = data if isinstance(data, dict) else {}
            ok = (
                isinstance(fields.get("command"), str)
                and fields["command"]
                and re.fullmatch(r"[0-9a-f]{7,40}(-dirty)?", str(fields.get("revision", "")))
                and re.fullmatch(r"\d{4}-\d{2}-\d{2}", str(fields.get("date", "")))
            )
            if not ok:
                bad.append(f"{path}: no top-level command, revision and date")
        else:
            described = [
                md
                for md in path.parent.glob("*.md")
                if path.name in md.read_text() and _md_ok(md.read_text())
            ]
            if not described:
                bad.append(f"{path}: named by no Markdown file of its folder with a block")
    return bad


def test_every_results_file_says_how_it_was_made() -> None:
    files = results_files(ROOT)
    assert files
    assert problems(files) == []


def test_the_check_finds_what_is_missing(tmp_path: Path) -> None:
    block = "> command: `telesocial table1 --seeds 0-2`\n> revision: 5367717\n> date: 2026-12-17\n"
    (tmp_path / "good.md").write_text(f"# Good\n\n{block}\nfig.png is the figure.\n")
    (tmp_path / "fig.png").write_bytes(b"\x89PNG")
    (tmp_path / "lone.gif").write_bytes(b"GIF89a")
    (tmp_path / "bad.md").write_text("# Bad\n\nMade by hand.\n")
    (tmp_path / "good.json").write_text(
        json.dumps({"command": "x", "revision": "5367717", "date": "2026-12-17"})
    )
    (tmp_path / "bad.json").write_text(json.dumps({"command": "x"}))
    found = problems(sorted(tmp_path.iterdir()))
    assert [Path(line.split(":")[0]).name for line in found] == ["bad.json", "bad.md", "lone.gif"]
