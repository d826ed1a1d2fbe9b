"""scripts/ and benchmarks/ import nothing from tests/ (tests may import them): what a
benchmark and its CI test share lives on the benchmark's side (benchmarks/fuzz_targets.py,
benchmarks/kill_resume.py) or in the library, so a test can change without breaking a
recorded benchmark.

pyproject.toml's import-linter states the same as a forbidden contract (these folders have no
__init__.py and are read as namespace packages; tests/test_import_layers.py runs it). This
test reads the files itself with ast, so that it also sees what the linter resolves as
another package: a bare `import conftest` or `from recording_checks import ...` after a
`sys.path` insert of tests/ (scripts import their siblings that way).
"""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("scripts", "benchmarks")


def _imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in `path`, at any depth."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and not node.level:
            found.append((node.lineno, node.module or ""))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
    return found


def _imports_from_tests(path: Path, siblings: set[str]) -> list[tuple[int, str]]:
    """(line, module) of the imports of `path` from tests/: the package `tests`, or a bare
    name of a tests/ module that is not also one of `siblings` (the folder's own modules)."""
    test_modules = {p.stem for p in (REPO / "tests").glob("*.py")}
    return [(line, module) for line, module in _imported_modules(path)
            if (top := module.split(".")[0]) == "tests"
            or (top in test_modules and top not in siblings)]


def test_scripts_and_benchmarks_import_nothing_from_tests():
    files = sorted(p for folder in FOLDERS for p in (REPO / folder).rglob("*.py"))
    assert len(files) > 10, files
    siblings = {p.stem for p in files}
    bad = [f"{p.relative_to(REPO).as_posix()}:{line} imports {module}"
           for p in files for line, module in _imports_from_tests(p, siblings)]
    assert not bad, ("move what a script or benchmark shares with a test to the benchmark's "
                     "side or the library (tests may import from benchmarks):\n" + "\n".join(bad))


def test_the_check_sees_an_import_from_tests(tmp_path):
    src = tmp_path / "bench.py"
    src.write_text("import numpy\nfrom pipeline.mapping import tsdf\nimport benchmarks.kill_resume\n\n"
                   "def main():\n    from tests.conftest import TINY_MODEL\n"
                   "    import tests.test_fuzz_parsers\n    from conftest import REPO\n"
                   "    from probe_common import heldout_sequences\n    from . import sibling\n")
    assert _imports_from_tests(src, {"probe_common"}) == [
        (6, "tests.conftest"), (7, "tests.test_fuzz_parsers"), (8, "conftest")]
