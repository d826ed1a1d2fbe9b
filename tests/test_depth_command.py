"""`afmap depth`: full-resolution KITTI depth PNGs, the standard KITTI protocol, pose options."""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from configs.synth import SynthConfig
from pipeline.cli import main
from tests.conftest import require_shared

RAW_DRIVE = ("data", "kitti_raw", "2011_09_26", "2011_09_26_drive_0000_sync")

# A small AFNet (random weights, seeded): the command's plumbing does not depend on how good
# the depth is, and it keeps these tests to seconds on two cores.




@pytest.fixture(scope="module")
def synth_seq(tmp_path_factory):
    from pipeline.data.synth import generate_sequence

    root = tmp_path_factory.mktemp("synth")
    return generate_sequence(SynthConfig(seed=31, frames=8, width=416, height=128), root, "00",
                             progress=False)


# ---------------------------------------------------------------------- the real raw excerpt
def _raw_calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, rest = line.partition(":")
        try:
            out[key.strip()] = np.array([float(v) for v in rest.split()])
        except ValueError:
            pass  # calib_time
    return out


def _independent_lidar_depth(drive: Path, index: int) -> np.ndarray:
    """KITTI's recipe written out again: P_rect_02 @ R_rect_00 @ [R|T]velo_to_cam, the
    nearest point per pixel, at the image's full 1242x375."""
    c2c = _raw_calib(drive.parent / "calib_cam_to_cam.txt")
    v2c = _raw_calib(drive.parent / "calib_velo_to_cam.txt")
    P = c2c["P_rect_02"].reshape(3, 4)
    R_rect = np.eye(4)
    R_rect[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    Tvc = np.eye(4)
    Tvc[:3, :3] = v2c["R"].reshape(3, 3)
    Tvc[:3, 3] = v2c["T"]
    velo = np.fromfile(drive / "velodyne_points" / "data" / f"{index:010d}.bin",
                       np.float32).reshape(-1, 4)
    X = np.hstack([velo[:, :3].astype(np.float64), np.ones((len(velo), 1))])
    uvz = X @ (P @ R_rect @ Tvc).T
    z = uvz[:, 2]
    front = z > 0
    u = np.round(uvz[front, 0] / z[front]).astype(int)
    v = np.round(uvz[front, 1] / z[front]).astype(int)
    z = z[front]
    inside = (u >= 0) & (u < 1242) & (v >= 0) & (v < 375)
    depth = np.full((375, 1242), np.inf)
    np.minimum.at(depth, (v[inside], u[inside]), z[inside])
    depth[np.isinf(depth)] = 0
    return depth


@pytest.mark.slow
def test_raw_drive_depth_pngs_and_abs_rel_match_an_independent_evaluation(tiny_checkpoint,
                                                                          tmp_path, capsys):
    drive = require_shared(*RAW_DRIVE)
    out = tmp_path / "depth"
    # The tiny network at a small inference size: what is checked is the export and the
    # evaluation at full resolution, which do not depend on how good the depth is.
    assert main(["depth", "--sequence", str(drive), "--poses", "kiss-icp", "--camera", "2",
                 "--checkpoint", str(tiny_checkpoint), "--size", "320x96", "--out", str(out),
                 "--quiet"]) == 0
    pngs = sorted((out / "depth").glob("*.png"))
    assert [p.name for p in pngs] == [f"{i:010d}.png" for i in range(56)]  # as the images
    abs_rel, abs_rel_med = [], []
    for i, p in enumerate(pngs):
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == (375, 1242)
        pred = raw.astype(np.float64) / 256.0
        gt = _independent_lidar_depth(drive, i)
        H, W = gt.shape
        crop = np.zeros_like(gt, bool)  # Garg et al.'s crop
        crop[int(0.40810811 * H):int(0.99189189 * H), int(0.03594771 * W):int(0.96405229 * W)] = 1
        valid = crop & (gt > 1e-3) & (gt < 80)
        g, d = gt[valid], pred[valid]
        abs_rel.append(np.mean(np.abs(np.clip(d, 1e-3, 80) - g) / g))
        scaled = np.clip(d * np.median(g) / np.median(d), 1e-3, 80)
        abs_rel_med.append(np.mean(np.abs(scaled - g) / g))
    m = json.loads((out / "metrics.json").read_text())
    assert m["protocol"] == {"name": "kitti", "min_depth": 1e-3, "max_depth": 80.0, "crop": "garg"}
    assert m["kitti"]["frames"] == 56 and len(m["per_frame"]) == 56
    # Same formula on the same stored depth: equal up to float64 summation order.
    assert m["kitti"]["abs_rel"] == pytest.approx(np.mean(abs_rel), abs=1e-6)
    assert m["kitti_median"]["abs_rel"] == pytest.approx(np.mean(abs_rel_med), abs=1e-6)
    assert set(m) >= {"afnet", "scale_ratio", "model_depth_range_m", "protocol_afnet"}
    mean_row = (out / "metrics.csv").read_text().splitlines()[-1].split(",")
    assert mean_row[0] == "mean" and float(mean_row[3]) == pytest.approx(np.mean(abs_rel), abs=1e-6)
    assert (out / "poses.txt").read_text().count("\n") == 56
    assert "median-scaled" in capsys.readouterr().out


def test_orb_mono_takes_the_camera_the_raw_drive_has():
    from configs.poses import MonoOrbConfig
    from pipeline.data.sequence_spec import open_sequence
    from slam_adapters.orb_mono import MonoOrbSource

    drive = open_sequence(str(require_shared(*RAW_DRIVE)))
    src = MonoOrbSource(MonoOrbConfig())
    assert drive.cameras == (2,) and src.camera(drive) == 2
    src.check(drive)  # camera 0 is not asked for


# ---------------------------------------------------------------------- images folder
def _image_folder(seq, folder: Path, frames) -> Path:
    folder.mkdir(parents=True)
    for i in frames:
        shutil.copy(seq.path / "image_2" / f"{i:06d}.png", folder / f"photo_{i}.png")
    K = seq.calib.K(2)
    (folder.parent / "K.txt").write_text("\n".join(" ".join(repr(float(v)) for v in r) for r in K) + "\n")
    return folder.parent / "K.txt"


def test_images_folder_is_single_view_at_full_resolution(synth_seq, tiny_checkpoint, tmp_path,
                                                         capsys):
    K_file = _image_folder(synth_seq, tmp_path / "photos", [0, 3, 6])
    out = tmp_path / "out"
    assert main(["depth", "--images", str(tmp_path / "photos"), "--intrinsics", str(K_file),
                 "--checkpoint", str(tiny_checkpoint), "--size", "128x64", "--out", str(out),
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "single-view" in text and "no LiDAR" in text
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["single_view"] is True and manifest["mode"] == "images (single-view)"
    assert manifest["inference_size"] == [128, 64] and manifest["image_size"] == [416, 128]
    assert not (out / "metrics.json").exists()
    names = sorted(p.name for p in (out / "depth").glob("*.png"))
    assert names == ["photo_0.png", "photo_3.png", "photo_6.png"]
    raw = cv2.imread(str(out / "depth" / "photo_3.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (128, 416)
    d = raw / 256.0
    assert d.min() >= 1.0 - 1 / 256 and d.max() <= 60.0 + 1 / 256  # the model's range
    # Single-view: an image's depth does not depend on the other images of the folder.
    K_alone = _image_folder(synth_seq, tmp_path / "alone" / "photos", [3])
    out2 = tmp_path / "out2"
    assert main(["depth", "--images", str(tmp_path / "alone" / "photos"), "--intrinsics",
                 str(K_alone), "--checkpoint", str(tiny_checkpoint), "--size", "128x64",
                 "--out", str(out2), "--quiet"]) == 0
    alone = cv2.imread(str(out2 / "depth" / "photo_3.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(alone, raw)


@pytest.mark.parametrize("text, line", [
    ("718.8 0 607.2\n0 nan 185.2\n0 0 1\n", 2),
    ("calib_time: 09-Jan-2012 13:57:47\nP_rect_02: 7.2e2 0 6.0e2 4.4e1 0 NaN 1.7e2 0.2 0 0 1 0\n", 2),
    ("P2: 7.2e2 0 6.0e2 4.4e1 0 7.2e2 1.7e2 zero 0 0 1 0\n", 1),
])
def test_bad_intrinsics_one_line_error_nothing_written(synth_seq, tiny_checkpoint, tmp_path,
                                                       capsys, text, line):
    _image_folder(synth_seq, tmp_path / "photos", [0])
    bad = tmp_path / "bad_K.txt"
    bad.write_text(text)
    out = tmp_path / "out"
    assert main(["depth", "--images", str(tmp_path / "photos"), "--intrinsics", str(bad),
                 "--checkpoint", str(tiny_checkpoint), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{bad}:{line}:" in err
    assert not out.exists()


def test_intrinsics_from_a_kitti_calib_file_pick_the_camera():
    from afmap_core.image_folder import read_intrinsics

    c2c = require_shared("data", "kitti_raw", "2011_09_26", "calib_cam_to_cam.txt")
    K = read_intrinsics(c2c, camera=2)
    np.testing.assert_array_equal(K, [[7.215377e+02, 0, 6.095593e+02],
                                      [0, 7.215377e+02, 1.728540e+02], [0, 0, 1]])


# ---------------------------------------------------------------------- pose-source options
def test_pose_option_from_set_reaches_orb_mono_on_camera_2(synth_seq, tiny_checkpoint, tmp_path):
    from configs.poses import MonoOrbConfig
    from slam_adapters.orb_mono import MonoOrbSource
    from slam_adapters.trajectory import read_kitti

    out = tmp_path / "out"
    assert main(["depth", "--sequence", str(synth_seq.path), "--poses", "orb-mono", "--set",
                 "poses.camera=2", "poses.scale_policy=none", "--checkpoint",
                 str(tiny_checkpoint), "--size", "128x64", "--out", str(out), "--quiet"]) == 0
    written = read_kitti(out / "poses.txt").poses
    direct = MonoOrbSource(MonoOrbConfig(camera=2, scale_policy="none")).estimate(
        synth_seq, progress=False)
    np.testing.assert_allclose(written, direct.poses, atol=1e-9)
    m = json.loads((out / "metrics.json").read_text())
    assert m["pose_options"]["camera"] == 2 and m["pose_options"]["scale_policy"] == "none"
    # What the source itself reports having tracked on.
    assert m["pose_source_info"]["camera"] == 2
    assert m["pose_source_info"]["scale_policy"] == "none"


def test_pose_options_reach_run_and_table_configs(tmp_path, capsys):
    from afmap_core.errors import ConfigError
    from pipeline.cli.common import config_with_pose_options, split_pose_settings
    from configs.loading import parse_settings

    # afmap run: --set poses.KEY and a --poses-config file, the file first, --set over it.
    yml = tmp_path / "poses.yaml"
    yml.write_text("deskew: true\nmax_range_m: 50\n")
    assert main(["run", "--sequence", "x", "--out", str(tmp_path / "r"), "--poses", "kiss-icp",
                 "--poses-config", str(yml), "--set", "poses.max_range_m=70",
                 "--print-config"]) == 0
    import yaml

    cfg = yaml.safe_load(capsys.readouterr().out)
    assert cfg["pose_options"]["kiss-icp"]["deskew"] is True
    assert cfg["pose_options"]["kiss-icp"]["max_range_m"] == 70
    # afmap table: a bare key goes to each source that has it, SOURCE.KEY to that one only.
    over, items = split_pose_settings(parse_settings(
        ["poses.camera=2", "poses.orb-stereo.cameras=[2,3]", "poses.deskew=true"]))
    base = config_with_pose_options(None, over, items, None,
                                    sources=["gt", "orb-stereo", "orb-mono", "kiss-icp"])
    assert base.pose_options.options_for("orb-mono")["camera"] == 2
    assert base.pose_options.options_for("orb-stereo")["cameras"] == (2, 3)
    assert base.pose_options.options_for("kiss-icp")["deskew"] is True
    # A bad option in the file: one line naming the file and line.
    yml.write_text("deskew: true\nmax_rnage_m: 50\n")
    with pytest.raises(ConfigError, match=re.escape(f"{yml}:2: 'max_rnage_m' is not an option")):
        config_with_pose_options(None, {"poses": "kiss-icp"}, [], str(yml))
    assert main(["table", "--sequences", "x", "--poses", "kiss-icp", "--out", str(tmp_path / "t"),
                 "--set", "poses.camera=2"]) == 1
    assert "'camera' is not an option of the pose source(s) kiss-icp" in capsys.readouterr().err


def test_precision_reaches_both_exports_and_fp16_on_the_cpu_is_refused(synth_seq, tiny_checkpoint,
                                                                       tmp_path, capsys):
    """afmap depth --precision (the run config's depth.precision): bf16 autocast on the CPU
    gives depth near fp32's but not the same bits, for a sequence and for an image folder,
    and is part of the export's identity; fp16 on the CPU is one line before anything."""
    from afmap_core.kitti_io import read_depth_png

    common = ["--checkpoint", str(tiny_checkpoint), "--size", "128x64", "--quiet",
              "--set", "depth.device=cpu"]
    depth = {}
    for p in ("fp32", "bf16"):
        out = tmp_path / f"seq_{p}"
        assert main(["depth", "--sequence", str(synth_seq.path), "--poses", "gt",
                     "--precision", p, "--out", str(out), *common]) == 0
        depth[p] = np.stack([read_depth_png(f) for f in sorted((out / "depth").glob("*.png"))])
        ident = json.loads((out / "manifest.json").read_text())["identity"]
        assert ident.get("precision") == (None if p == "fp32" else p)
    a, b = depth["fp32"], depth["bf16"]
    valid = (a > 0) & (b > 0)
    rel = np.abs(b[valid] - a[valid]) / a[valid]
    assert valid.mean() > 0.9 and 0 < np.median(rel) < 0.02, (valid.mean(), np.median(rel))

    K_file = _image_folder(synth_seq, tmp_path / "photos", [0, 1])
    folder = tmp_path / "photos"
    single = {}
    for p in ("fp32", "bf16"):
        out = tmp_path / f"img_{p}"
        assert main(["depth", "--images", str(folder), "--intrinsics", str(K_file),
                     "--precision", p, "--out", str(out), *common]) == 0
        single[p] = np.stack([read_depth_png(f) for f in sorted((out / "depth").glob("*.png"))])
    assert not np.array_equal(single["fp32"], single["bf16"])
    ok = single["fp32"] > 0
    assert np.median(np.abs(single["bf16"][ok] - single["fp32"][ok]) / single["fp32"][ok]) < 0.02

    out = tmp_path / "fp16"
    capsys.readouterr()
    assert main(["depth", "--sequence", str(synth_seq.path), "--poses", "gt", "--precision",
                 "fp16", "--out", str(out), *common]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'fp16' needs a CUDA device" in err[0]
    assert not out.exists()
