"""The mapping run: outputs, map accuracy, recording, resume, bad input."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from afmap_core.errors import CheckpointError, DataError
from afmap_core.kitti import KittiSequence
from configs.loading import load
from configs.run import RunConfig
from configs.synth import SynthConfig
from tests.conftest import TINY_MODEL, require_shared


@pytest.fixture(scope="module")
def synth_seq(tmp_path_factory) -> KittiSequence:
    from pipeline.data.synth import generate_sequence

    root = tmp_path_factory.mktemp("synth")
    cfg = SynthConfig(seed=21, frames=10, width=416, height=128)
    return generate_sequence(cfg, root, "00", progress=False)




def _cfg(ckpt, **over) -> RunConfig:
    return load(RunConfig, None, {"depth.checkpoint": str(ckpt), "depth.threads": 1,
                                      "record.map_every": 3, **over})


def test_fusing_true_depth_gives_the_true_surfaces(synth_seq, tmp_path):
    """The fusion itself is right: true depth and poses give a mesh on the true surfaces."""
    import open3d as o3d

    from pipeline.data.synth import build_world
    from pipeline.data.synth.generate import RECORD_NAME
    from pipeline.mapping.mapping_run import MappingRun
    from pipeline.mapping.tsdf import distance_to_surface

    cfg = _cfg("unused", **{"depth.source": "ground-truth", "tsdf.voxel_size": 0.1,
                            "record.enabled": False})
    out = MappingRun(cfg, synth_seq, tmp_path / "run", progress=False).run()
    mesh = o3d.t.io.read_triangle_mesh(out.paths["mesh"])
    verts = mesh.vertex.positions.numpy()
    assert len(verts) > 5000
    record = json.loads((synth_seq.path / RECORD_NAME).read_text())
    world = build_world(SynthConfig.model_validate(record["config"]))
    dist = distance_to_surface(verts, world.static_mesh())
    # Half a voxel would be 0.05 m; exact depth puts the median far below it.
    assert np.median(dist) < 0.05, np.median(dist)
    # Exact depth scores perfectly against itself.
    assert out.metrics["depth"]["fuse"]["abs_rel"] < 1e-3


def _run_with_every_pose_status(synth_seq, out: Path, **over):
    """A run with the true poses as a trajectory file whose status file holds every
    PoseStatus -> (the statuses given, frame by frame; the run's RunOutputs)."""
    from pipeline.mapping.mapping_run import MappingRun
    from slam_adapters.trajectory import PoseStatus, Trajectory

    T, R, I, L = (PoseStatus.TRACKED, PoseStatus.RECOVERED, PoseStatus.INTERPOLATED,
                  PoseStatus.LOST)
    given = [T, T, L, L, R, T, I, I, T, L]
    assert len(given) == len(synth_seq)
    poses = out.parent / f"{out.name}_poses.txt"
    Trajectory(synth_seq.gt_poses, np.array(given, dtype=np.int8), source="test").write_kitti(poses)
    cfg = _cfg("unused", **{"poses": f"file:{poses}", "depth.source": "ground-truth",
                            "tsdf.voxel_size": 0.2, **over})
    return given, MappingRun(cfg, synth_seq, out, progress=False).run()


def test_recording_pose_status_equals_the_status_file(synth_seq, tmp_path):
    """The recording's pose-status plot and log read as poses.status.txt, frame by frame,
    for every PoseStatus."""
    from pipeline.mapping.recording_layout import POSE_STATUS, POSE_STATUS_CODE
    from slam_adapters.trajectory import PoseStatus, read_status, status_path
    from pipeline.mapping.recording_checks import read_scalars, read_text_logs

    out = tmp_path / "run"
    given, _ = _run_with_every_pose_status(synth_seq, out)
    status = read_status(status_path(out / "poses.txt"), len(synth_seq))
    assert status.tolist() == [int(s) for s in given]
    codes = read_scalars(out / "run.rrd", POSE_STATUS_CODE)
    assert codes == {t: float(s) for t, s in enumerate(status)}
    names = read_text_logs(out / "run.rrd", POSE_STATUS)
    assert names == {t: PoseStatus(int(s)).name.lower() for t, s in enumerate(status)}


@pytest.mark.slow
def test_run_outputs_recording_and_resume(synth_seq, tiny_checkpoint, tmp_path):
    from pipeline.mapping.mapping_run import MappingRun
    from pipeline.mapping.recording_layout import entities_per_frame
    from pipeline.mapping.recording_checks import check_recording, verify_with_cli

    cfg = _cfg(tiny_checkpoint)
    full = MappingRun(cfg, synth_seq, tmp_path / "full", progress=False).run()
    d = tmp_path / "full"
    for name in ("poses.txt", "map.ply", "mesh.ply", "run.rrd", "metrics.json", "manifest.json"):
        assert (d / name).is_file(), name
    for t in range(len(synth_seq)):
        for b in ("fuse", "single", "multi"):
            assert (d / "depth" / b / f"{t:06d}.png").is_file()
        assert (d / "confidence" / f"{t:06d}.npz").is_file()
    manifest = json.loads((d / "manifest.json").read_text())
    assert manifest["complete"] and len(manifest["checkpoint_sha256"]) == 64
    assert {"poses", "depth", "fusion", "export"} <= set(manifest["timings_s"])
    assert "torch" in manifest["versions"]
    metrics = json.loads((d / "metrics.json").read_text())
    assert metrics["frames"] == 10 and metrics["depth"]["fuse"]["frames"] == 10
    assert metrics["ground_truth"] == "dense" and "depth_dynamic" in metrics

    required = entities_per_frame("gt", depth_error=True, lidar=True, abs_rel=True)
    problems = check_recording(d / "run.rrd", list(range(10)), required)
    assert problems == []
    ok, text = verify_with_cli(d / "run.rrd")
    assert ok, text

    # Interrupt after 4 new frames, then start the same run again.
    part = MappingRun(cfg, synth_seq, tmp_path / "resumed", progress=False, stop_after=4)
    first = part.run()
    assert not json.loads((tmp_path / "resumed" / "manifest.json").read_text())["complete"]
    assert not (tmp_path / "resumed" / "run.rrd").exists()
    again = MappingRun(cfg, synth_seq, tmp_path / "resumed", progress=False).run()
    assert again.resumed_frames == 4
    r = tmp_path / "resumed"
    for t in range(10):
        for b in ("fuse", "single", "multi"):
            rel = Path("depth") / b / f"{t:06d}.png"
            assert (d / rel).read_bytes() == (r / rel).read_bytes(), rel
    assert (d / "poses.txt").read_bytes() == (r / "poses.txt").read_bytes()
    m_full = json.loads((d / "metrics.json").read_text())
    m_res = json.loads((r / "metrics.json").read_text())
    assert m_full == m_res
    assert full.map_points == again.map_points and full.mesh_triangles == again.mesh_triangles
    import open3d as o3d
    va = o3d.t.io.read_triangle_mesh(str(d / "mesh.ply")).vertex.positions.numpy()
    vb = o3d.t.io.read_triangle_mesh(str(r / "mesh.ply")).vertex.positions.numpy()
    np.testing.assert_array_equal(np.unique(va, axis=0), np.unique(vb, axis=0))


def test_output_folder_of_another_run_is_refused(synth_seq, tiny_checkpoint, tmp_path):
    from pipeline.mapping.mapping_run import MappingRun

    cfg = _cfg(tiny_checkpoint, **{"record.enabled": False})
    MappingRun(cfg, synth_seq, tmp_path / "a", progress=False, stop_after=1).run()
    other = _cfg(tiny_checkpoint, **{"record.enabled": False, "tsdf.voxel_size": 0.2})
    before = sorted(p.name for p in (tmp_path / "a").rglob("*"))
    with pytest.raises(DataError, match=r"holds another run .*config"):
        MappingRun(other, synth_seq, tmp_path / "a", progress=False).run()
    assert sorted(p.name for p in (tmp_path / "a").rglob("*")) == before
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="no manifest.json"):
        MappingRun(cfg, synth_seq, tmp_path / "b", progress=False).run()


def test_checkpoint_that_does_not_fit(synth_seq, tmp_path):
    from pipeline.mapping.mapping_run import MappingRun

    bad = tmp_path / "bad.pt"
    import torch
    torch.save({"format": "afmap-afnet", "version": 1, "config": TINY_MODEL,
                "state_dict": {"backbone.nonsense": torch.zeros(3)}, "extra": {}}, bad)
    with pytest.raises(CheckpointError, match="backbone"):
        MappingRun(_cfg(bad), synth_seq, tmp_path / "x", progress=False).run()
    with pytest.raises(CheckpointError, match="not found"):
        MappingRun(_cfg(tmp_path / "missing.pt"), synth_seq, tmp_path / "y", progress=False).run()


def test_fusion_switch_keeps_the_branches_and_refuses_an_untrained_module(tiny_checkpoint):
    import torch

    from afnet.checkpoint import load_depth_model

    own = load_depth_model(_cfg(tiny_checkpoint).depth, torch.device("cpu"))
    rule = load_depth_model(_cfg(tiny_checkpoint, **{"depth.fusion": "rule"}).depth,
                            torch.device("cpu"))
    assert own.config.fusion == "af" and rule.config.fusion == "rule"
    branches = {k: v for k, v in own.state_dict().items() if not k.startswith("fusion.")}
    assert all(torch.equal(rule.state_dict()[k], v) for k, v in branches.items())
    assert not any(k.startswith("fusion.") for k in rule.state_dict())
    # A guided module the checkpoint never trained would blend the branches at random.
    with pytest.raises(CheckpointError, match=r"tiny\.pt.*no\s+trained 'guided'"):
        load_depth_model(_cfg(tiny_checkpoint, **{"depth.fusion": "guided"}).depth,
                         torch.device("cpu"))


def test_real_sequence_06_grey_with_orb_stereo(tiny_checkpoint, tmp_path):
    from pipeline.mapping.mapping_run import MappingRun

    root = require_shared("data", "kitti_odometry")
    seq = KittiSequence.from_root(root, "06")
    with pytest.raises(DataError, match=r"camera 2 .*no P2 line"):
        MappingRun(_cfg(tiny_checkpoint), seq, tmp_path / "c2", progress=False).run()
    # The random network's depth is a plane about 14.8 m ahead that moves with the car, so
    # no voxel is seen twice: weight_threshold 0 keeps its points (an empty map fails a run).
    cfg = _cfg(tiny_checkpoint, poses="orb-stereo", **{"depth.camera": 0, "last_frame": 9,
                                                       "tsdf.weight_threshold": 0.0})
    out = MappingRun(cfg, seq, tmp_path / "06", progress=False).run()
    assert out.map_points > 0
    assert out.frames == 10
    m = json.loads((tmp_path / "06" / "metrics.json").read_text())
    assert m["ground_truth"] == "none" and m["depth"]["fuse"]["frames"] == 0
    assert m["trajectory"]["ate"]["rmse"] < 1.0
    assert (tmp_path / "06" / "mesh.ply").is_file()


def test_logged_map_is_thinned_but_map_ply_keeps_every_point(synth_seq, tiny_checkpoint, tmp_path):
    import open3d as o3d

    from pipeline.mapping.mapping_run import MappingRun
    from pipeline.mapping.recording_checks import read_point_counts

    cfg = _cfg(tiny_checkpoint, **{"depth.source": "ground-truth", "record.map_max_points": 1000})
    MappingRun(cfg, synth_seq, tmp_path / "run", progress=False).run()
    full = o3d.t.io.read_point_cloud(str(tmp_path / "run" / "map.ply")).point.positions.shape[0]
    logged = read_point_counts(tmp_path / "run" / "run.rrd")
    assert full > 1000
    # map_every 3 and the last frame; frame 0 alone has no voxel seen twice, so no map yet.
    assert sorted(logged) == [3, 6, 9]
    assert all(0 < n <= 1000 for n in logged.values()), logged
    assert logged[9] >= 1000 // 2  # every k-th point: thinned, not emptied


def test_run_names_every_pose_status_and_fuses_no_lost_frame(synth_seq, tmp_path):
    """metrics.json names each frame's PoseStatus as the status file holds it and counts
    every status; the fuse stage integrates every frame but a LOST one (its pose is a
    prediction)."""
    from afnet.model import DepthResult
    from configs.mapping import TsdfConfig
    from pipeline.mapping.frame_stages import CameraView, FrameResult, FrameScore, FuseStage
    from slam_adapters.trajectory import PoseStatus

    given, out = _run_with_every_pose_status(synth_seq, tmp_path / "run", **{"record.enabled": False})
    metrics = json.loads(Path(out.paths["metrics"]).read_text())
    assert [r["status"] for r in metrics["per_frame"]] == [s.name.lower() for s in given]
    assert metrics["pose_status"] == {"tracked": 4, "recovered": 1, "interpolated": 2, "lost": 3}

    integrated = []

    class Map:
        def integrate(self, depth, image, K, T_w_cam, mask):
            integrated.append(T_w_cam)

    d = np.full((4, 6), 5.0, np.float32)
    view = CameraView(np.zeros((4, 6, 3), np.uint8), np.eye(3), np.eye(4))
    fuse = FuseStage(Map(), TsdfConfig())
    for s in PoseStatus:
        fuse(FrameResult(0, 0, np.eye(4), s, view, DepthResult(d, d, d, d, d, d),
                         FrameScore(None, None, {})))
    assert len(integrated) == len(PoseStatus) - 1


def test_depth_precision_bf16_runs_and_fp16_on_the_cpu_fails_before_work(synth_seq, tiny_checkpoint,
                                                                          tmp_path):
    """depth.precision: bf16 autocast on the CPU moves the depth by what bf16 costs (8
    significant bits) and no more; fp16 needs CUDA and says so before anything is written."""
    from afmap_core import kitti_io
    from afmap_core.errors import ConfigError
    from pipeline.mapping.mapping_run import MappingRun

    cpu = {"record.enabled": False, "depth.device": "cpu"}
    with pytest.raises(ConfigError, match="'fp16' needs a CUDA device"):
        MappingRun(_cfg(tiny_checkpoint, **cpu, **{"depth.precision": "fp16"}), synth_seq,
                   tmp_path / "fp16", progress=False).run()
    assert not (tmp_path / "fp16").exists()
    depth = {}
    for precision in ("fp32", "bf16"):
        out = tmp_path / precision
        MappingRun(_cfg(tiny_checkpoint, **cpu, **{"depth.precision": precision}), synth_seq, out,
                   progress=False, stop_after=1).run()
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["identity"]["config"]["depth"]["precision"] == precision
        depth[precision] = kitti_io.read_depth_png(sorted((out / "depth" / "fuse").glob("*.png"))[0])
    rel = np.abs(depth["bf16"] - depth["fp32"]) / np.maximum(depth["fp32"], 1e-3)
    assert 0 < np.median(rel) < 0.02, np.median(rel)


def test_each_image_of_the_depth_camera_is_read_once(synth_seq, tiny_checkpoint, tmp_path,
                                                     monkeypatch):
    """The view of frame t and the network's windows (which read a frame ahead) share one
    decode of each image file (frame_stages.DepthCamera keeps the latest few, read-only)."""
    from collections import Counter

    from pipeline.mapping.mapping_run import MappingRun

    cfg = _cfg(tiny_checkpoint, **{"record.enabled": False})
    synth_seq.image_size(cfg.depth.camera)  # the sequence learns the size from frame 0 once
    reads = Counter()
    image = type(synth_seq).image

    def counted(seq, index, cam):
        reads[(index, cam)] += 1
        return image(seq, index, cam)

    monkeypatch.setattr(type(synth_seq), "image", counted)
    out = MappingRun(cfg, synth_seq, tmp_path / "run", progress=False).run()
    assert out.metrics["depth"]["fuse"]["frames"] == len(synth_seq)
    depth_camera = {t: n for (t, cam), n in reads.items() if cam == cfg.depth.camera}
    assert depth_camera == {t: 1 for t in range(len(synth_seq))}
