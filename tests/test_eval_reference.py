"""`afmap eval` with the released checkpoint gives the import path's depth on the reference window.

../shared/reference/afnet_official holds the released checkpoint's layout (fill_weights.py:
deterministic weights, a stand-in for model_kitti.pth) and what the authors' code outputs with
those weights for two 3-frame windows (reference_io.npz; case a: 96x320). The import tests
(tests/test_afnet_checkpoint.py) feed those inputs to `load_official_checkpoint`'s model as
tensors and get the authors' depth within 2e-3 m.

Those inputs cannot be a split fixture as they are: they are normalised floats, not images
(denormalised, 3.2 % of their values fall outside 0..255 and none is a whole grey level). So
the fixture here is the nearest set of files: a drive of three frames whose camera-2 PNGs are
the reference images denormalised, clipped to 0..255 and rounded to 8 bits, at the network's
320x96 (no resize), in drive order source 1, reference, source 2 (so `afmap eval`'s window of
frame 1 takes them in the reference's order); a day calibration whose P_rect_02 has the
reference's K (and the excerpt's camera-2 offset from camera 0); a pose file (`--poses
file:DIR`) of T_w_cam0 that gives exactly the reference's world-to-camera-2 extrinsics; and
the authors' multi-view depth as the frame's annotated depth. What it shows, in two links:

1. the import path on the reference's own inputs is the authors' code (2e-3 m, as the import
   tests; repeated here so this module proves the chain by itself);
2. `afmap eval --checkpoint model_kitti.pth` on the fixture (images read from PNG, K from the
   day's calibration, extrinsics from the poses through the rig, the window chosen by the
   estimator, the depth written as a 16-bit PNG) gives the import path's depth for the same
   8-bit inputs within 2e-3 m plus the PNG's half step (1/512 m).

What differs from the authors' outputs is the 8-bit rounding and clipping of the inputs alone;
with these random weights it moves the depth a lot (measured on the multi-view depth: median
0.44 m, max 7.5 m, AbsRel 0.048), so the authors' outputs themselves cannot be the target of
link 2; measured, link 2 holds to the PNG's rounding alone (max 0.00195 m).
Runtime, on 2 CPU cores shared with a training job and under nice 19: about 60 s for the
module (building the weights and the model ~12 s; each evaluation of one frame, ConvNeXt-T at
320x96, 12-15 s, of which the network ~10 s).
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from afmap_core import kitti_io
from afmap_core.kitti_splits import annotated_depth_path
from configs.model import ModelConfig
from pipeline.cli import main
from tests.conftest import SHARED, require_shared

REFERENCE = ("reference", "afnet_official")
CASE = "a"  # 96x320; case b (128x416) goes through the same code at another size
DATE, NUM, MODE = "2011_09_26", "0001", "val"
DRIVE = f"{DATE}_drive_{NUM}_sync"
#: Drive frame -> view of the reference window (0 the reference): source 1 lies behind the
#: reference (camera centre z = -0.8 m), source 2 ahead (+0.8 m).
VIEW_OF_FRAME = (1, 0, 2)
REF_FRAME = 1
#: The import tests' depth tolerance, plus half the 1/256 m step of a depth PNG.
TOL = 2e-3 + 0.5 / 256
BRANCHES = {"multi": ("d_multi", "depth_pred"), "single": ("d_single", "depth_pred_2")}

#: The fixture has no LiDAR, OXTS or timestamps, said once per drive; expected here.
pytestmark = pytest.mark.filterwarnings("ignore::afmap_core.kitti_raw.MissingDataWarning")


@pytest.fixture(scope="module")
def reference() -> dict:
    ref = require_shared(*REFERENCE)
    data = np.load(ref / "reference_io.npz")
    return {k[len(CASE) + 1:]: data[k] for k in data.files if k.startswith(CASE + "_")}


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """The released checkpoint's stand-in, saved as the user's model_kitti.pth would be."""
    import torch

    ref = require_shared(*REFERENCE)
    spec = importlib.util.spec_from_file_location("afnet_fill_weights", ref / "fill_weights.py")
    fill = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fill)
    path = tmp_path_factory.mktemp("ckpt") / "model_kitti.pth"
    torch.save(fill.official_state_dict(), path)
    return path


def _as_images(normalised: np.ndarray) -> np.ndarray:
    """(N, 3, H, W) normalised -> (N, H, W, 3) uint8: the nearest 8-bit images."""
    cfg = ModelConfig()
    mean = np.asarray(cfg.image_mean)[None, :, None, None]
    std = np.asarray(cfg.image_std)[None, :, None, None]
    values = (normalised.astype(np.float64) * std + mean) * 255.0
    return np.clip(np.round(values), 0, 255).astype(np.uint8).transpose(0, 2, 3, 1)


def _calib_text(K: np.ndarray, excerpt_day: Path) -> str:
    """calib_cam_to_cam.txt: camera 0 and 2 with the reference's K; camera 2 sits where the
    excerpt's day has it relative to camera 0 (its P_rect_02's t = inv(K) @ P[:, 3])."""
    from afmap_core.kitti_raw import read_cam_to_cam

    P_real, R_rect = read_cam_to_cam(excerpt_day / "calib_cam_to_cam.txt")
    offset = np.linalg.solve(P_real[2][:, :3], P_real[2][:, 3])
    P0 = np.hstack([K, np.zeros((3, 1))])
    P2 = np.hstack([K, (K @ offset)[:, None]])

    def line(key, M):
        return f"{key}: " + " ".join(repr(float(v)) for v in np.ravel(M)) + "\n"

    return line("R_rect_00", R_rect) + line("P_rect_00", P0) + line("P_rect_02", P2)


@pytest.fixture(scope="module")
def layout(reference, tmp_path_factory) -> Path:
    """Data root with the reference window as a drive, its poses and a one-line split."""
    from afmap_core.kitti_raw import KittiRawDrive

    root = tmp_path_factory.mktemp("kitti_reference")
    day = root / "rawdata" / DATE
    day.mkdir(parents=True)
    K = reference["K_full"][:3, :3].astype(np.float64)
    (day / "calib_cam_to_cam.txt").write_text(_calib_text(K, require_shared("data", "kitti_raw",
                                                                           "2011_09_26")))
    images = _as_images(reference["images"])
    for frame, view in enumerate(VIEW_OF_FRAME):
        kitti_io.write_image(day / DRIVE / "image_02" / "data" / f"{frame:010d}.png",
                             images[view])
    calib = KittiRawDrive(day / DRIVE).calib
    E = reference["extrinsics_world_to_cam"].astype(np.float64)
    # T_w_cam2 = inv(E); the rig: T_w_cam0 = T_w_cam2 @ T_cam2_cam0.
    poses = np.stack([np.linalg.inv(E[view]) @ calib.T_cam_cam0(2) for view in VIEW_OF_FRAME])
    kitti_io.write_poses(root / "poses" / f"{DRIVE}.txt", poses)
    kitti_io.write_depth_png(annotated_depth_path(root, MODE, DRIVE, REF_FRAME),
                             reference["depth_pred"][0, 0])
    (root / "split.txt").write_text(f"{DATE} {NUM} {MODE} {REF_FRAME}\n")
    return root


def _fixture_inputs(layout: Path, reference: dict):
    """The window as the import tests feed it, (1, 3, 3, H, W), K, E, but with the fixture's
    8-bit images read back from its PNGs."""
    import torch

    from afnet.model import normalize_image

    frames = {view: frame for frame, view in enumerate(VIEW_OF_FRAME)}
    folder = layout / "rawdata" / DATE / DRIVE / "image_02" / "data"
    images = torch.stack([normalize_image(kitti_io.read_image(folder / f"{frames[v]:010d}.png",
                                                              colour=True)) for v in range(3)])
    return (images[None], torch.from_numpy(reference["K_full"])[None],
            torch.from_numpy(reference["extrinsics_world_to_cam"])[None])


@pytest.fixture(scope="module")
def imported(checkpoint):
    from afnet.checkpoint import load_official_checkpoint

    return load_official_checkpoint(checkpoint, fusion="none")


def test_the_import_path_is_the_authors_code_on_their_inputs(imported, reference):
    import torch

    with torch.inference_mode():
        out = imported(torch.from_numpy(reference["images"])[None],
                       torch.from_numpy(reference["K_full"])[None],
                       torch.from_numpy(reference["extrinsics_world_to_cam"])[None])
    for ours, theirs in BRANCHES.values():
        err = np.abs(getattr(out, ours).numpy() - reference[theirs]).max()
        assert err < 2e-3, f"{ours}: max error {err:.3g} m against the authors' {theirs}"


def test_the_fixture_is_the_reference_input_rounded_to_8_bits(layout, reference):
    images, K, E = _fixture_inputs(layout, reference)
    cfg = ModelConfig()
    grey_level = 1 / 255 / np.asarray(cfg.image_std)[:, None, None]  # one level, normalised
    diff = np.abs(images[0].numpy() - reference["images"]) / grey_level
    clipped = _as_images(reference["images"]).transpose(0, 3, 1, 2) % 255 == 0
    assert diff[~clipped].max() <= 0.5 + 1e-3  # rounding, at most half a level
    assert clipped.mean() < 0.05  # and clipping, on the 3 % of values outside 0..255


@pytest.mark.slow  # the released architecture built and loaded for each evaluation
@pytest.mark.parametrize("branch", list(BRANCHES))
def test_eval_with_the_released_checkpoint_gives_the_import_paths_depth(
        layout, checkpoint, imported, reference, tmp_path, branch):
    import torch

    out = tmp_path / "eval"
    assert main(["eval", "--split", str(layout / "split.txt"), "--data-root", str(layout),
                 "--checkpoint", str(checkpoint), "--poses", f"file:{layout / 'poses'}",
                 "--size", "320x96", "--branch", branch, "--save-depth", "--out", str(out),
                 "--quiet"]) == 0
    got = kitti_io.read_depth_png(out / "depth" / DRIVE / f"{REF_FRAME:010d}.png")
    with torch.inference_mode():
        want = getattr(imported(*_fixture_inputs(layout, reference)), BRANCHES[branch][0])
    want = want[0, 0].numpy()
    assert got.shape == want.shape == (96, 320)
    err = np.abs(got - want).max()
    assert err <= TOL, f"afmap eval's {branch} depth vs the import path: max {err:.3g} m"
    # In fact nothing but the PNG's rounding separates them (measured: 1/512 m).
    assert err <= 0.5 / 256 + 1e-4, f"max {err:.3g} m: more than the depth PNG's rounding"
    # Scored against the authors' multi-view depth (the annotated PNG), the table says what
    # the 8-bit inputs alone change (multi: AbsRel 0.048, paper protocol).
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 1 and m["checkpoint"] == str(checkpoint)
    assert m["overall"]["afnet"]["frames"] == 1


def test_shared_reference_is_where_the_tests_look():
    """The tests above skip, naming the path, when ../shared is absent."""
    if not SHARED.exists():
        pytest.skip(f"needs {SHARED} (the project's ../shared data), which is absent")
    assert SHARED.joinpath(*REFERENCE, "reference_io.npz").is_file()
