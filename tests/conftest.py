"""Shared fixtures: where ../shared is, and skipping cleanly when it is absent."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("AFMAP_SHARED", REPO.parent / "shared"))
KITTI = SHARED / "data" / "kitti_odometry"


def require_shared(*parts: str) -> Path:
    """Path under ../shared, or skip the test naming the missing path."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs {path} (the project's ../shared data), which is absent")
    return path


@pytest.fixture
def kitti_root() -> Path:
    return require_shared("data", "kitti_odometry")
