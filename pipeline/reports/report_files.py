"""Writing report tables: Markdown, CSV and JSON side by side, and plots.

A report folder holds `report.md` (the tables and plots, with the protocol, the
checkpoint, the sequences and the versions so a reader can regenerate it), the
same numbers as `*.csv` and `*.json`, and PNG plots.
"""
from __future__ import annotations

import base64
import csv
import io
import math
from pathlib import Path

from afmap_core.atomic import atomic_path, write_json, write_text
from afmap_core.provenance import code_version, file_sha256, package_versions


def fmt(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def markdown_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) if not isinstance(v, str) else v for v in r) + " |"
              for r in rows]
    return "\n".join(lines)


def write_csv(path: Path, header: list[str], rows: list[list]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    write_text(path, buf.getvalue())


def save_figure(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, bbox_inches="tight")


def png_data_uri(fig) -> str:
    """A matplotlib figure as a PNG data: URI (report.html embeds its figures)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def provenance(checkpoint: str | None, protocol: str, sequences: list[str], command: list[str]
               ) -> str:
    lines = ["## How this report was made", "",
             f"- command: `{' '.join(command)}`",
             f"- code version: `{code_version()}`",
             f"- depth protocol: {protocol}"]
    if checkpoint:
        sha = file_sha256(checkpoint) if Path(checkpoint).is_file() else "missing"
        lines.append(f"- checkpoint: `{checkpoint}` (sha256 `{sha[:16]}...`)")
    lines.append("- sequences: " + ", ".join(f"`{s}`" for s in sequences))
    lines.append("- versions: " + ", ".join(f"{k} {v}" for k, v in package_versions().items()))
    return "\n".join(lines)


__all__ = ["fmt", "markdown_table", "write_csv", "write_json", "save_figure", "png_data_uri",
           "provenance"]
