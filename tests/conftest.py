"""Shared fixtures: where ../shared is, and skipping cleanly when it is absent."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from configs.model import tiny_model_options

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("AFMAP_SHARED", REPO.parent / "shared"))
KITTI = SHARED / "data" / "kitti_odometry"


def pytest_configure(config) -> None:
    """Under pytest-xdist (`-n N`), each worker gets its share of the cores for torch and
    OpenMP (set before any test module imports torch), so N workers do not oversubscribe
    the machine; a run without xdist is left as it is."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if workers:
        os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // workers)))


#: The modules that take longest (minutes of setup), in that order: run first, so that under
#: pytest-xdist's `--dist loadfile` (make test) they start at once on their workers and the
#: short modules fill the other worker around them, instead of the longest starting last
#: (it held one worker for 6 of the suite's 11 minutes with the other one idle at the end).
LONGEST_FIRST = ("test_shipped_slam_table.py", "test_review_browser.py", "test_batch_ray.py",
                 "test_pose_sources.py", "test_stereo_landmarks.py", "test_shipped_checkpoint.py")


def pytest_collection_modifyitems(session, config, items) -> None:
    """LONGEST_FIRST's modules first, the others in their collected order (a stable sort)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def require_shared(*parts: str) -> Path:
    """Path under ../shared, or skip the test naming the missing path."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs {path} (the project's ../shared data), which is absent")
    return path


@pytest.fixture(scope="session")
def synth_cache(request, tmp_path_factory) -> Path:
    """Where tests keep generated synthetic sequences: pytest's cache folder (kept between
    sessions, never the checkout's cache/), or a session tmp dir without the cache plugin."""
    cache = getattr(request.config, "cache", None)
    return cache.mkdir("synth") if cache is not None else tmp_path_factory.mktemp("synth")


#: A small AFNet (random weights, seed 0) for the tests of the stages around the network:
#: their plumbing does not depend on how good the depth is, and it keeps them to seconds.
#: Defined in configs.model, which benchmarks/kill_resume.py shares.
TINY_MODEL = tiny_model_options()


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """An afmap checkpoint of TINY_MODEL (the same bytes in every session)."""
    import torch

    from afnet.checkpoint import save_checkpoint
    from afnet.model import AFNet
    from configs.model import ModelConfig

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(AFNet(ModelConfig.model_validate(TINY_MODEL)), path)
    return path


@pytest.fixture
def kitti_root() -> Path:
    return require_shared("data", "kitti_odometry")
