"""A non-editable install finds the shipped checkpoint: the wheel carries it as data, and
configs.run.shipped_checkpoint looks under the environment's prefix when no checkout holds it."""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import configs.run as run_config
from tests.conftest import REPO


def test_shipped_checkpoint_is_found_under_the_prefix_without_a_checkout(tmp_path, monkeypatch):
    checkout = tmp_path / "site-packages"          # code installed from a wheel: no checkpoints/
    checkout.mkdir()
    monkeypatch.setattr(run_config, "REPO", checkout)
    prefix = tmp_path / "venv"
    assert run_config.shipped_checkpoint(prefix) == checkout / "checkpoints" / "afnet_cpu.pt"
    installed = prefix / "share" / "afmap" / "checkpoints" / "afnet_cpu.pt"
    installed.parent.mkdir(parents=True)
    installed.write_bytes(b"weights")
    assert run_config.shipped_checkpoint(prefix) == installed
    (checkout / "checkpoints").mkdir()              # a checkout's own copy comes first
    (checkout / "checkpoints" / "afnet_cpu.pt").write_bytes(b"weights")
    assert run_config.shipped_checkpoint(prefix) == checkout / "checkpoints" / "afnet_cpu.pt"


@pytest.mark.slow
def test_the_wheel_carries_the_shipped_checkpoint(tmp_path):
    shipped = REPO / "checkpoints" / "afnet_cpu.pt"
    src = tmp_path / "src"  # a copy: building writes build/ and *.egg-info into the source
    for name in ("pyproject.toml", "README.md"):
        src.mkdir(exist_ok=True)
        shutil.copy2(REPO / name, src / name)
    for package in ("afmap_core", "configs", "afnet", "slam_adapters", "pipeline", "checkpoints"):
        shutil.copytree(REPO / package, src / package,
                        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps",
                    "--no-build-isolation", "-q", "-w", str(tmp_path)], check=True,
                   capture_output=True, cwd=tmp_path)
    wheel, = tmp_path.glob("afmap-*.whl")
    with zipfile.ZipFile(wheel) as z:
        entry = next(n for n in z.namelist() if n.endswith("/share/afmap/checkpoints/afnet_cpu.pt"))
        assert ".data/data/" in entry
        assert z.getinfo(entry).file_size == shipped.stat().st_size
        assert z.read(entry) == shipped.read_bytes()
