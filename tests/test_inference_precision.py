"""Inference precision and device: bf16 autocast on the CPU against fp32, channels_last, and
what a device that is not there says.

The network is the shipped checkpoint (trained weights, at its own size), the frame the
real raw excerpt's frame 4 with its window's sources 3 and 5 (tests/split_layout.py's first
drive), posed by kiss-icp. bf16 keeps 8 significant bits, a relative step of 2^-8 (0.4 %),
so the depth moves by about that: measured on this frame (fused, single, multi) a median of
0.58, 0.27 and 0.40 % of the fp32 depth (0.071, 0.030, 0.041 m) and a 95th percentile of
3.6, 1.1 and 2.9 %; the test allows a median of 1 % and a 95th percentile of 6 %. (The
issue's 1e-2 m median is for autocast on CUDA, fp16's 11 bits; bf16 on the CPU is coarser.)
channels_last only reorders the same fp32 arithmetic: measured max 3.8e-5 m, allowed 2e-4.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from afmap_core.device import describe_device, resolve_device
from afmap_core.errors import ConfigError
from afnet.precision import inference_precision
from pipeline.cli import main
from tests.split_layout import drive_dir, write_layout

FRAME = 4
BRANCHES = ("fuse", "single", "multi")

#: The excerpt has no OXTS and no timestamps, said once per drive; expected here.
pytestmark = pytest.mark.filterwarnings("ignore::afmap_core.kitti_raw.MissingDataWarning")


@pytest.fixture(scope="module")
def window(tmp_path_factory):
    """(shipped model, the drive, its kiss-icp poses)."""
    from afmap_core.kitti_raw import KittiRawDrive
    from afnet.checkpoint import load_depth_model
    from configs.run import DepthStageConfig
    from slam_adapters import get_pose_source

    root = write_layout(tmp_path_factory.mktemp("kitti"))
    drive = KittiRawDrive(drive_dir(root, "2011_09_26", "0000"))
    poses = get_pose_source("kiss-icp").estimate(drive, progress=False).poses
    model = load_depth_model(DepthStageConfig(), torch.device("cpu"))
    return model, drive, poses


def _depth(model, drive, poses, precision="fp32"):
    from afnet.sequence import SequenceDepthEstimator

    est = SequenceDepthEstimator.for_camera(model, drive, 2, poses, frames=[3, 4, 5],
                                            precision=precision)
    return est.estimate(1)


@pytest.mark.slow  # the shipped network on one window twice: 5-11 s of CPU time each
def test_bf16_autocast_depth_is_fp32_depth_to_bf16_precision(window):
    model, drive, poses = window
    fp32, bf16 = _depth(model, drive, poses), _depth(model, drive, poses, "bf16")
    for branch in BRANCHES:
        a, b = fp32.depth(branch), bf16.depth(branch)
        assert b.dtype == np.float32 and b.shape == a.shape
        rel = np.abs(b - a) / a
        assert np.median(rel) < 0.01, (branch, np.median(rel))
        assert np.percentile(rel, 95) < 0.06, (branch, np.percentile(rel, 95))
        assert not np.array_equal(a, b)  # bf16 did run


@pytest.mark.slow  # the shipped network on one window twice: 5-11 s of CPU time each
def test_channels_last_gives_the_same_depth(window):
    from afnet.checkpoint import load_depth_model
    from afnet.model import use_channels_last
    from configs.run import DepthStageConfig

    model, drive, poses = window
    cl = use_channels_last(load_depth_model(DepthStageConfig(), torch.device("cpu")))
    a, b = _depth(model, drive, poses), _depth(cl, drive, poses)
    for branch in BRANCHES:
        err = np.abs(a.depth(branch) - b.depth(branch)).max()
        assert err < 2e-4, (branch, err)


def test_precisions_that_cannot_run_are_refused():
    with pytest.raises(ConfigError, match="'fp16' needs a CUDA device .* use 'bf16'"):
        inference_precision(torch.device("cpu"), "fp16")
    with pytest.raises(ConfigError, match="expected one of fp32, bf16, fp16"):
        inference_precision(torch.device("cpu"), "int8")


def test_eval_refuses_fp16_on_the_cpu_before_any_work(tmp_path, tiny_checkpoint, capsys):
    root = write_layout(tmp_path / "kitti")
    out = tmp_path / "out"
    assert main(["eval", "--split", str(root / "split.txt"), "--data-root", str(root),
                 "--checkpoint", str(tiny_checkpoint), "--poses", "kiss-icp", "--set",
                 "depth.device=cpu", "--precision", "fp16", "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'fp16' needs a CUDA device" in err[0]
    assert not out.exists()


def test_devices_that_are_not_there_say_why():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert describe_device(torch.device("cpu")) == f"cpu ({torch.get_num_threads()} threads)"
    with pytest.raises(ConfigError, match="expected 'auto', 'cpu', 'cuda' or 'cuda:N'"):
        resolve_device("tpu")
    if torch.cuda.is_available():
        n = torch.cuda.device_count()
        with pytest.raises(ConfigError, match=f"torch sees {n} CUDA device"):
            resolve_device(f"cuda:{n}")
        assert describe_device(resolve_device("cuda")).startswith("cuda:0 (")
    else:
        for name in ("cuda", "cuda:1"):
            with pytest.raises(ConfigError, match="torch sees no CUDA device: .*(CPU-only "
                                                  "build|finds no GPU).*use device 'cpu'"):
                resolve_device(name)


def test_shared_data_is_where_the_tests_look():
    from tests.conftest import SHARED

    if not SHARED.exists():
        pytest.skip(f"needs {SHARED} (the project's ../shared data), which is absent")
    assert Path(SHARED, "data", "kitti_raw", "2011_09_26").is_dir()
