"""Imports of project modules stay at the top of a module, except where docs/layout.md says
why not: a function-local import elsewhere is a hidden dependency that the import contract
and a reader of the module's head do not see."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROJECT = ("afmap_core", "afnet", "configs", "pipeline", "slam_adapters")
LIBRARY = ("afmap_core", "afnet", "configs", "pipeline", "slam_adapters")

#: Where the library defers a project import, and the heavy library it keeps out: each is
#: named in docs/layout.md ("Imports").
DEFERRED = {
    ("pipeline/mapping/mapping_run.py", "pipeline.mapping.recording"): "rerun",
    ("pipeline/mapping/run_outputs.py", "afnet.model"): "torch",
    ("pipeline/mapping/run_outputs.py", "afnet.pose_correction"): "torch",
    ("slam_adapters/depth_scale.py", "afnet.sequence"): "torch",
    ("slam_adapters/orb_mono.py", "afnet.checkpoint"): "torch",
    ("slam_adapters/orb_mono.py", "configs.run"): "torch",
    ("pipeline/mapping/batch.py", "pipeline.mapping.mapping_run"): "ray",
    ("pipeline/mapping/batch.py", "afnet.checkpoint"): "ray",
    ("pipeline/mapping/batch.py", "afmap_core.device"): "ray",
    ("pipeline/mapping/batch.py", "afnet.sequence"): "ray",
    ("pipeline/mapping/batch.py", "pipeline.mapping.tsdf"): "ray",
}
#: The command line defers every stage so that `afmap --help` loads none of torch, open3d,
#: rerun or ray (tests/test_cli.py checks what a help loads).
DEFERRING_PACKAGES = ("pipeline/cli/",)


def _deferred_imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every project import inside a function of `path`."""
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.ImportFrom):
                module = node.module or ""
                if node.level or module.split(".")[0] in PROJECT:
                    found.append((node.lineno, "." * node.level + module))
            elif isinstance(node, ast.Import):
                found += [(node.lineno, a.name) for a in node.names
                          if a.name.split(".")[0] in PROJECT]
    return found


def _library_files() -> list[Path]:
    return sorted(p for pkg in LIBRARY for p in (REPO / pkg).rglob("*.py"))


def test_project_imports_are_deferred_only_where_the_layout_says():
    unexpected, seen = [], set()
    for path in _library_files():
        rel = path.relative_to(REPO).as_posix()
        if rel.startswith(DEFERRING_PACKAGES):
            continue
        for line, module in _deferred_imports(path):
            if (rel, module) in DEFERRED:
                seen.add((rel, module))
            else:
                unexpected.append(f"{rel}:{line} imports {module} inside a function")
    assert not unexpected, ("move these to the top of the module, or name the heavy library "
                            "they keep out in DEFERRED and docs/layout.md:\n"
                            + "\n".join(unexpected))
    stale = set(DEFERRED) - seen
    assert not stale, f"DEFERRED names imports that are no longer deferred: {sorted(stale)}"


def test_the_layout_names_every_deferred_import():
    layout = (REPO / "docs" / "layout.md").read_text()
    for (rel, module), heavy in DEFERRED.items():
        assert rel in layout and module in layout, f"docs/layout.md does not name {rel} -> {module}"


def test_the_counter_sees_a_deferred_import(tmp_path):
    # The check itself: a function-local import of a project module is found, a top-level
    # one and a third-party one are not.
    src = tmp_path / "m.py"
    src.write_text("import numpy\nfrom afnet import model\n\n"
                   "def f():\n    import cv2\n    from pipeline.mapping import tsdf\n"
                   "    from . import sibling\n    return tsdf\n")
    assert _deferred_imports(src) == [(6, "pipeline.mapping"), (7, ".")]
