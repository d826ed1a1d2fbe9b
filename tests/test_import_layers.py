"""The package layers (pyproject.toml [tool.importlinter], docs/layout.md): no package imports
one above it, and the command line starts without the heavy libraries."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from importlinter.cli import lint_imports

REPO = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept(monkeypatch, capsys):
    monkeypatch.chdir(REPO)
    code = lint_imports(config_filename=str(REPO / "pyproject.toml"), no_cache=True, no_logo=True)
    out = capsys.readouterr().out
    assert code == 0, out
    assert "3 kept, 0 broken" in out


def test_a_broken_contract_is_reported(tmp_path, monkeypatch, capsys):
    """The checker sees the project's imports: the layers turned upside down are broken."""
    config = tmp_path / "upside_down.ini"
    config.write_text("[importlinter]\nroot_packages =\n    afmap_core\n    pipeline\n\n"
                      "[importlinter:contract:upside-down]\nname = upside down\ntype = layers\n"
                      "layers =\n    afmap_core\n    pipeline\n")
    monkeypatch.chdir(REPO)
    assert lint_imports(config_filename=str(config), no_cache=True, no_logo=True) == 1
    assert "BROKEN" in capsys.readouterr().out


def test_command_line_starts_without_torch_open3d_rerun_or_ray():
    """`afmap --help` and every command's --help build the whole typer app; the stages load
    when a command runs."""
    probe = ("import contextlib, io, sys; from pipeline.cli import build_command, main\n"
             "for line in [['--help']] + [[c, '--help'] for c in build_command().commands]:\n"
             "    with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
             "        main(line)\n"
             "print(sorted({'torch', 'open3d', 'rerun', 'ray'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
