"""Issue 41, items 4, 5 and 10: outputs that cannot be written, garbage at exit 0, and
the smaller cases.

Each test is one probe case of benchmarks/RESULTS_faults.md. A full disk is a real
tmpfs of a few MB where this machine lets the tests mount one (root, `mount -t tmpfs`;
skipped, saying why, where it does not) and an injected writer fault everywhere, so
that CI always checks that no output is published broken. Runs are a tiny synthetic
sequence and a tiny random-weight network: seconds each.
"""
from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afmap_core.errors import CheckpointError, ConfigError, DataError, OutputError, PoseError

REPO = Path(__file__).resolve().parents[1]
SPEC = "synth:11:8:160x48"


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from pipeline.data.sequence_spec import open_sequence

    return open_sequence(SPEC, cache_dir=tmp_path_factory.mktemp("cache"), progress=False)


def cfg_of(ckpt, **over):
    from configs.loading import load
    from configs.run import RunConfig

    return load(RunConfig, None, {"depth.checkpoint": str(ckpt), "depth.threads": 1,
                                  "record.map_every": 4, **over})


def manifest_status(out: Path) -> str:
    return json.loads((out / "manifest.json").read_text())["processes"][-1]["status"]


def afmap(args: list, capsys) -> tuple[int, str, str]:
    from pipeline.cli import main

    rc = main([str(a) for a in args])
    got = capsys.readouterr()
    return rc, got.out, got.err


def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def cli(args: list, cwd: Path, timeout: float = 150) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=timeout)


def assert_nothing_broken_published(out: Path) -> None:
    """Every output under its final name is whole; no temporary file is left."""
    from pipeline.mapping.recording_reader import check_recording
    from pipeline.mapping.tsdf import ply_complete

    for ply in out.glob("*.ply"):
        assert ply.stat().st_size > 0 and ply_complete(ply), ply
    for rrd in out.glob("*.rrd"):
        check_recording(rrd)
    for js in out.glob("*.json"):
        json.loads(js.read_text())
    assert [p.name for p in out.rglob(".*") if p.name != ".afmap.lock"] == []


# ---------------------------------------------------------------- 4. a full disk
@pytest.fixture
def small_disk(tmp_path):
    """A 2 MB tmpfs at tmp_path/disk (root only); `remount(size)` grows it. Unmounted after."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs for the disk-full cases needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)],
                       capture_output=True, text=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip() or r.returncode}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


@pytest.mark.parametrize("size, record", [("2m", True), ("1200k", False)])
def test_full_disk_is_one_line_nothing_broken_is_published_and_a_rerun_completes(
        small_disk, seq, tiny_checkpoint, tmp_path, size, record):
    subprocess.run(["mount", "-o", f"remount,size={size}", str(small_disk)], check=True)
    out = small_disk / "run"
    args = ["run", "--sequence", seq.path, "--out", out, "--checkpoint", tiny_checkpoint,
            "--quiet", "--set", "depth.threads=1", f"record.enabled={str(record).lower()}"]
    r = cli(args, cwd=tmp_path)  # the timeout: rerun's flush once hung here for good
    assert r.returncode == 1, r.stderr
    line = [ln for ln in r.stderr.splitlines() if "afmap run: error" in ln]
    assert len(line) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"{out}/" in line[0] and "free on" in line[0], line[0]
    assert manifest_status(out) == "failed: OutputError"
    assert_nothing_broken_published(out)
    subprocess.run(["mount", "-o", "remount,size=32m", str(small_disk)], check=True)
    r = cli(args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert manifest_status(out) == "complete"
    assert_nothing_broken_published(out)
    assert (out / "mesh.ply").is_file() and (out / "run.rrd").is_file() == record


@pytest.mark.parametrize("fault", ["returns False", "truncates"])
def test_open3d_writer_failure_is_never_published(seq, tiny_checkpoint, tmp_path, monkeypatch,
                                                  fault):
    import open3d as o3d

    from pipeline.mapping.mapping_run import MappingRun

    real = o3d.t.io.write_triangle_mesh

    def broken(path, mesh, *a, **k):
        if fault == "returns False":
            return False
        real(path, mesh, *a, **k)  # a disk that filled up: RPly complains, open3d says True
        with open(path, "r+b") as f:
            f.truncate(f.seek(0, 2) // 2)
        return True

    monkeypatch.setattr(o3d.t.io, "write_triangle_mesh", broken)
    out = tmp_path / "run"
    cfg = cfg_of(tiny_checkpoint, **{"record.enabled": False})
    with pytest.raises(OutputError, match=r"mesh\.ply: open3d could not write it \(.* free on"):
        MappingRun(cfg, seq, out, progress=False).run()
    assert not (out / "mesh.ply").exists()
    assert manifest_status(out) == "failed: OutputError"
    assert_nothing_broken_published(out)
    monkeypatch.setattr(o3d.t.io, "write_triangle_mesh", real)
    summary = MappingRun(cfg, seq, out, progress=False).run()
    assert summary.mesh_triangles > 0 and manifest_status(out) == "complete"


def test_enospc_names_the_output_and_the_free_space(tmp_path, monkeypatch):
    from afmap_core import atomic

    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", full)
    with pytest.raises(OutputError) as info:
        atomic.write_json(tmp_path / "metrics.json", {"a": 1})
    msg = str(info.value)
    assert msg.startswith(f"{tmp_path / 'metrics.json'}: no space left") and "free on" in msg
    assert list(tmp_path.iterdir()) == []


def test_recording_on_a_full_disk_fails_in_bounded_time_and_leaves_nothing(tmp_path,
                                                                           monkeypatch):
    import time

    from pipeline.mapping import recording
    from pipeline.mapping.recording import RunRecording

    monkeypatch.setattr(recording, "FLUSH_TIMEOUT_S", 20.0)
    path = tmp_path / "run.rrd"
    rec = RunRecording(path, jpeg_quality=None)
    assert rec._pipe is not None  # rerun writes through our pipe, never straight to disk

    class FullDisk:
        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        def close(self):
            pass

    rec._pipe._file = FullDisk()
    img = np.random.default_rng(0).integers(0, 255, (48, 64), dtype=np.uint8)
    d = np.full((48, 64), 5.0, np.float32)
    t0 = time.monotonic()
    with pytest.raises(OutputError, match=r"run\.rrd: no space left on the device"):
        for i in range(recording.FLUSH_EVERY_FRAMES):
            rec.log_frame(i, 0.1 * i, image=img, K=np.eye(3), T_w_cam=np.eye(4), d_fuse=d,
                          d_single=d, d_multi=d, m_single=d / 5, m_multi=d / 5, m_warp=d / 5)
        rec.close()
    assert time.monotonic() - t0 < 20
    rec.__exit__(OutputError, None, None)  # as the mapping run does on its way out
    assert [p.name for p in tmp_path.iterdir()] == []


# ---------------------------------------------------------------- 5. garbage at exit 0
def test_checkpoint_with_nan_weights_is_refused_at_load(tmp_path, tiny_checkpoint):
    import torch

    from afnet.checkpoint import load_depth_model

    payload = torch.load(tiny_checkpoint, map_location="cpu", weights_only=True)
    state = payload["state_dict"]
    name = next(k for k, v in state.items() if v.is_floating_point() and v.numel() > 1)
    state[name] = state[name].clone()
    state[name].view(-1)[0] = float("nan")
    bad = tmp_path / "nan.pt"
    torch.save(payload, bad)
    with pytest.raises(CheckpointError, match=r"nan\.pt: 1 tensor\(s\) hold NaN or infinite "
                                              r"values, first '" + name):
        load_depth_model(cfg_of(bad).depth, torch.device("cpu"))


def test_run_whose_every_frame_is_lost_fails_saying_so(seq, tiny_checkpoint, tmp_path, capsys):
    """kiss-icp on scans with no points: every frame LOST."""
    import shutil

    shutil.copytree(seq.root, tmp_path / "kitti")
    path = tmp_path / "kitti" / "sequences" / "00"
    for scan in (path / "velodyne").glob("*.bin"):
        scan.write_bytes(b"")
    out = tmp_path / "run"
    rc, _, err = afmap(["run", "--sequence", path, "--poses", "kiss-icp", "--out", out,
                        "--checkpoint", tiny_checkpoint, "--quiet", "--set", "depth.threads=1",
                        "record.enabled=false"], capsys)
    assert rc == 1
    assert "lost every one of the 8 frames" in one_line(err)
    assert manifest_status(out) == "failed: PoseError"
    assert not (out / "map.ply").exists() and not (out / "metrics.json").exists()


def test_run_whose_map_is_empty_fails_saying_so(seq, tiny_checkpoint, tmp_path):
    from pipeline.mapping.mapping_run import MappingRun

    out = tmp_path / "run"
    cfg = cfg_of(tiny_checkpoint, **{"record.enabled": False, "tsdf.min_depth": 500.0,
                                     "tsdf.max_depth": 600.0})
    with pytest.raises(DataError, match="the map is empty: no surface of the 8 frames' depth"):
        MappingRun(cfg, seq, out, progress=False).run()
    assert not (out / "map.ply").exists() and not (out / "mesh.ply").exists()
    assert manifest_status(out) == "failed: DataError"


def test_empty_map_files_are_valid_ply(tmp_path):
    import open3d as o3d

    from configs.mapping import TsdfConfig
    from pipeline.mapping.tsdf import TsdfMap

    tsdf = TsdfMap(TsdfConfig())
    assert tsdf.save(tmp_path / "m.ply", tmp_path / "s.ply") == (0, 0)
    assert len(o3d.t.io.read_point_cloud(str(tmp_path / "m.ply")).point.positions) == 0
    assert tsdf.save_point_cloud(tmp_path / "none.ply", write_empty=False) == 0
    assert not (tmp_path / "none.ply").exists()


# ---------------------------------------------------------------- 10. smaller
def test_poses_config_takes_inline_yaml(tmp_path):
    from pipeline.cli.common import config_with_pose_options

    cfg = config_with_pose_options(None, {"poses": "kiss-icp"}, [], "deskew: true")
    assert cfg.pose_options.options_for("kiss-icp")["deskew"] is True
    with pytest.raises(ConfigError, match="'deskw' is not an option"):
        config_with_pose_options(None, {"poses": "kiss-icp"}, [], "deskw: true")
    with pytest.raises(ConfigError, match=r"nofile\.yaml: pose options file not found, nor an "
                                          "inline YAML mapping"):
        config_with_pose_options(None, {"poses": "kiss-icp"}, [], "nofile.yaml")


def test_duplicate_yaml_key_is_refused_with_file_and_line(tmp_path):
    from configs.loading import load
    from configs.poses import pose_config_items
    from configs.run import RunConfig

    f = tmp_path / "run.yaml"
    f.write_text("tsdf:\n  voxel_size: 0.1\n  max_depth: 20\n  voxel_size: 0.2\n")
    with pytest.raises(ConfigError, match=rf"^{f}:4: key 'voxel_size' is given twice "
                                          r"\(lines 2 and 4\)"):
        load(RunConfig, f)
    p = tmp_path / "poses.yaml"
    p.write_text("deskew: true\ndeskew: false\n")
    with pytest.raises(ConfigError, match=rf"^{p}:2: key 'deskew' is given twice"):
        pose_config_items(p, ["kiss-icp"])
    merged = tmp_path / "merge.yaml"  # YAML's merge key may be overridden: not a duplicate
    merged.write_text("base: &b {a: 1}\nother:\n  <<: *b\n  a: 2\n")
    from configs.loading import read_yaml_mapping

    assert read_yaml_mapping(merged, "x")["other"] == {"a": 2}


SIGTERM_AT_FRAME_3 = """
import os, signal, sys
from afnet.sequence import SequenceDepthEstimator
from pipeline.cli import main
real = SequenceDepthEstimator.estimate
def estimate(self, t, *a, **k):
    if t == 3:
        os.kill(os.getpid(), signal.SIGTERM)
    return real(self, t, *a, **k)
SequenceDepthEstimator.estimate = estimate
sys.exit(main(sys.argv[1:]))
"""


def test_sigterm_stops_a_run_as_ctrl_c_does(seq, tiny_checkpoint, tmp_path):
    out = tmp_path / "run"
    args = ["run", "--sequence", str(seq.path), "--out", str(out), "--checkpoint",
            str(tiny_checkpoint), "--quiet", "--set", "depth.threads=1", "record.enabled=false"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-c", SIGTERM_AT_FRAME_3, *args], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=150)
    assert r.returncode == 128 + signal.SIGTERM, r.stderr
    assert "Traceback" not in r.stderr
    assert "terminated (SIGTERM)" in r.stderr and "Resume with:" in r.stderr
    assert manifest_status(out) == "interrupted"
    assert [p.name for p in out.rglob(".*") if p.name != ".afmap.lock"] == []


def test_nan_voxel_size_must_be_a_finite_number():
    from configs.loading import load
    from configs.run import RunConfig

    for value in ("nan", float("nan"), float("inf")):  # --set gives YAML's .nan, .inf as floats
        with pytest.raises(ConfigError, match="tsdf.voxel_size: Input should be a finite number"):
            load(RunConfig, None, {"tsdf.voxel_size": value})


def test_checkpoint_that_is_a_folder_says_so(tmp_path):
    import torch

    from afnet.checkpoint import load_depth_model

    with pytest.raises(CheckpointError, match=rf"^{tmp_path}: is a folder; expected a "
                                              "checkpoint file"):
        load_depth_model(cfg_of(tmp_path).depth, torch.device("cpu"))


def test_view_of_a_failed_run_says_it_failed_and_a_garbage_rrd_is_refused(tmp_path, capsys):
    run = tmp_path / "failed"
    run.mkdir()
    (run / "manifest.json").write_text(json.dumps({
        "complete": False, "identity": {"config": {"record": {"enabled": True}}},
        "processes": [{"status": "failed: OutputError",
                       "error": "/x/run.rrd: no space left on the device (0 B free on /x)"}]}))
    rc, _, err = afmap(["view", run, "--web"], capsys)
    assert rc == 1
    line = one_line(err)
    assert "the run failed (manifest.json: failed: OutputError: /x/run.rrd: no space" in line
    assert "record.enabled" not in line
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "run.rrd").write_bytes(np.random.default_rng(0).bytes(5000))
    rc, out, err = afmap(["view", garbage, "--web"], capsys)
    assert rc == 1 and "web viewer" not in out
    assert f"{garbage / 'run.rrd'}: cannot be read as a rerun recording" in one_line(err)
