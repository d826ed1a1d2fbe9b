"""docs/layout.md's walk from `afmap run` to report.html names only files that exist."""
from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HEADING = "## From `afmap run` to report.html"


def _walk() -> str:
    text = (REPO / "docs" / "layout.md").read_text()
    assert HEADING in text, "docs/layout.md lost its walk from afmap run to report.html"
    return text.split(HEADING, 1)[1].split("\n## ", 1)[0]


def test_every_file_the_walk_names_exists():
    walk = _walk()
    named = re.findall(r"`?((?:[A-Za-z_]+/)+[A-Za-z_]+\.py)`?", walk)
    assert len(named) >= 15, named           # the walk names the files it goes through
    missing = [p for p in dict.fromkeys(named) if not (REPO / p).is_file()]
    assert not missing, f"docs/layout.md's walk names files that do not exist: {missing}"


def test_the_walk_is_one_paragraph_from_the_command_to_the_report():
    paragraphs = [p for p in _walk().split("\n\n") if p.strip()]
    body = [p for p in paragraphs if "afmap run --sequence" in p]
    assert len(body) == 1 and "report.html" in body[0] and "pipeline/cli/commands/run.py" in body[0]
