"""Nothing gets through, nothing is lost: bad inputs and faults around a mapping run.

Each test is one case of issue 22: a wrong input is one line naming what was
wrong and is found before the output folder is touched; a damaged or
interrupted run folder is repaired on resume; two processes never share a
folder or a cache entry.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from afmap_core.errors import AfmapError, CheckpointError, ConfigError, DataError
from afmap_core.kitti import KittiSequence
from configs.loading import load
from configs.run import RunConfig

REPO = Path(__file__).resolve().parents[1]
SPEC = "synth:11:8:160x48"


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def seq(cache) -> KittiSequence:
    from pipeline.data.sequence_spec import open_sequence

    return open_sequence(SPEC, cache_dir=cache, progress=False)


@pytest.fixture(scope="module")
def ckpt(tiny_checkpoint) -> Path:
    return tiny_checkpoint


def cfg_of(ckpt, **over) -> RunConfig:
    return load(RunConfig, None, {"depth.checkpoint": str(ckpt), "depth.threads": 1,
                                      "record.map_every": 4, **over})


def copy_seq(seq: KittiSequence, dst: Path) -> Path:
    """A copy of the synthetic KITTI root (sequences/00 + poses/00.txt) to corrupt."""
    shutil.copytree(seq.root, dst)
    return dst / "sequences" / "00"


def cli(args: list[str], cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


# ---------------------------------------------------------------- 1. pose source first
def test_pose_source_error_is_found_before_the_output_folder_is_claimed(seq, ckpt, tmp_path):
    from pipeline.mapping.mapping_run import MappingRun

    path = copy_seq(seq, tmp_path / "kitti")
    (path.parent.parent / "poses" / "00.txt").unlink()
    shutil.rmtree(path / "velodyne")
    calib = (path / "calib.txt").read_text().splitlines()
    (path / "calib.txt").write_text("\n".join(ln for ln in calib if not ln.startswith("P1")))
    bare = KittiSequence(path)
    out = tmp_path / "out"
    cases = [("orb-foo", ConfigError, "unknown pose source"),
             (f"file:{tmp_path / 'none.txt'}", DataError, "trajectory file is missing"),
             ("gt", DataError, "needs ground truth"),
             ("kiss-icp", DataError, "needs LiDAR"),
             ("orb-stereo", DataError, "P1")]
    for poses, error, text in cases:
        with pytest.raises(error, match=text):
            MappingRun(cfg_of(ckpt, poses=poses), bare, out, progress=False).run()
        assert not out.exists(), poses
    # A folder whose run failed before storing anything (as earlier versions left it)
    # does not block the corrected command.
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps({"run_key": "other", "complete": False,
                                                   "identity": {"config": "old"}}))
    (tmp_path / "traj.txt").write_bytes((seq.root / "poses" / "00.txt").read_bytes())
    good = cfg_of(ckpt, poses=f"file:{tmp_path / 'traj.txt'}", **{"record.enabled": False})
    summary = MappingRun(good, bare, out, progress=False).run()
    assert summary.frames == 8 and (out / "mesh.ply").is_file()


# ---------------------------------------------------------------- 2. image sizes
def test_image_of_another_size_is_refused_before_work(seq, ckpt, tmp_path):
    import cv2

    from pipeline.mapping.mapping_run import MappingRun
    from slam_adapters.registry import get_pose_source

    path = copy_seq(seq, tmp_path / "kitti")

    def narrow(cam):
        img = cv2.imread(str(path / f"image_{cam}" / "000005.png"), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(path / f"image_{cam}" / "000005.png"), img[:, :120])

    narrow(2)
    bad = KittiSequence(path)
    with pytest.raises(DataError, match=r"image_2/000005.png: image is 120x48 but frame 0 "
                                        r"of camera 2 is 160x48"):
        MappingRun(cfg_of(ckpt), bad, tmp_path / "out", progress=False).run()
    assert not (tmp_path / "out").exists()
    # Read one at a time (as orb-stereo does), the odd image is a DataError, not cv2.error.
    narrow(0)
    bad = KittiSequence(path)
    with pytest.raises(DataError, match="image is 120x48"):
        get_pose_source("orb-stereo").estimate(bad, progress=False)


# ---------------------------------------------------------------- 3. checkpoints
@pytest.mark.slow
def test_files_that_are_not_checkpoints_give_one_clear_error(seq, tmp_path):
    import pickle

    import torch

    from afnet.checkpoint import load_depth_model

    marker = tmp_path / "code_ran"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    files = {"random.pt": np.random.default_rng(0).bytes(4096), "text.pt": b"hello\n" * 50,
             "empty.pt": b"", "evil.pkl": pickle.dumps(Evil())}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    torch.save({"x": Evil()}, tmp_path / "evil_torch.pt")
    torch.save([torch.zeros(3)], tmp_path / "list.pt")
    torch.save({"format": "afmap-afnet", "version": 1}, tmp_path / "hollow.pt")
    # Explicit formats on a few (the official one builds the full-size model each time).
    tries = [(name, "auto") for name in [*files, "evil_torch.pt", "list.pt"]]
    tries += [("text.pt", "official"), ("evil_torch.pt", "official"), ("random.pt", "afmap"),
              ("list.pt", "afmap")]
    for name, fmt in tries:
        if True:
            dcfg = cfg_of(tmp_path / name, **{"depth.checkpoint_format": fmt}).depth
            with pytest.raises(CheckpointError) as info:
                load_depth_model(dcfg, torch.device("cpu"))
            msg = str(info.value)
            assert "weights_only=False" not in msg and "\n" not in msg, msg
            assert name in msg, msg
            if fmt != "official" or name != "list.pt":
                assert "not an afmap or AFNet checkpoint" in msg or \
                    "not an afmap AFNet checkpoint" in msg, (name, fmt, msg)
    with pytest.raises(CheckpointError, match="damaged"):
        load_depth_model(cfg_of(tmp_path / "hollow.pt").depth, torch.device("cpu"))
    assert not marker.exists()
    # The command line: one line, exit 1.
    r = cli(["run", "--sequence", SPEC, "--out", str(tmp_path / "o"), "--checkpoint",
             str(tmp_path / "random.pt"), "--quiet"], cwd=tmp_path)
    assert r.returncode == 1
    assert "not an afmap or AFNet checkpoint" in one_line(r.stderr)


# ---------------------------------------------------------------- 4. damaged stored frames
def test_stored_frame_that_does_not_read_back_is_recomputed_with_a_warning(seq, ckpt, tmp_path):
    from pipeline.mapping.mapping_run import MappingRun, StoredDataWarning

    cfg = cfg_of(ckpt, **{"record.enabled": False})
    out = tmp_path / "run"
    MappingRun(cfg, seq, out, progress=False).run()
    before = {p.relative_to(out): p.read_bytes() for p in (out / "depth").rglob("*.png")}
    metrics = (out / "metrics.json").read_bytes()
    npz = out / "confidence" / "000003.npz"
    npz.write_bytes(npz.read_bytes()[:100])          # truncated zip
    (out / "depth" / "multi" / "000006.png").write_bytes(b"")  # 0-byte PNG
    with pytest.warns(StoredDataWarning) as caught:
        again = MappingRun(cfg, seq, out, progress=False).run()
    said = " ".join(str(w.message) for w in caught)
    assert "frame 3 is computed again" in said and "frame 6 is computed again" in said
    assert again.resumed_frames == 6
    after = {p.relative_to(out): p.read_bytes() for p in (out / "depth").rglob("*.png")}
    assert after == before
    assert (out / "metrics.json").read_bytes() == metrics
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["processes"][-1]["frames_recomputed"] == 2


# ---------------------------------------------------------------- 5. synthetic specs
@pytest.mark.parametrize("spec, text", [("synth:11:-5", "whole non-negative"),
                                        ("synth:11:0", "frames must be a positive"),
                                        ("synth:11:30:0x0", "width"),
                                        ("synth:x", "whole non-negative"),
                                        ("synth:1:2:3:4", "does not parse")])
def test_bad_synthetic_spec_is_one_config_error(spec, text, tmp_path):
    from pipeline.data.sequence_spec import open_sequence

    with pytest.raises(ConfigError, match=text):
        open_sequence(spec, cache_dir=tmp_path, progress=False)
    assert not any(tmp_path.iterdir())


def test_bad_synthetic_spec_on_the_command_line_is_one_line(tmp_path):
    r = cli(["run", "--sequence", "synth:11:30:0x0", "--out", str(tmp_path / "o")], cwd=tmp_path)
    assert r.returncode == 1
    assert "synth:11:30:0x0" in one_line(r.stderr)


# ---------------------------------------------------------------- 6. --out not writable
def test_out_that_is_a_file_or_read_only_is_refused_before_work(seq, ckpt, tmp_path,
                                                                 monkeypatch):
    import afmap_core.locks
    from pipeline.mapping.mapping_run import MappingRun

    cfg = cfg_of(ckpt, **{"record.enabled": False})
    (tmp_path / "afile").write_text("x")
    for out in (tmp_path / "afile", tmp_path / "afile" / "sub"):
        with pytest.raises(DataError, match="--out is a file, not a folder"):
            MappingRun(cfg, seq, out, progress=False).run()
    done = tmp_path / "done"
    MappingRun(cfg, seq, done, progress=False).run()
    calls = []
    import afnet.sequence
    monkeypatch.setattr(afnet.sequence.SequenceDepthEstimator, "estimate",
                        lambda *a, **k: calls.append(1))
    os.chmod(done, 0o555)
    try:
        if os.geteuid() == 0:  # root writes anyway: make the lock file fail as for a user
            def refuse(path):
                raise PermissionError(13, "Permission denied", str(path))
            monkeypatch.setattr(afmap_core.locks, "_open_lock_file", refuse)
        with pytest.raises(DataError, match=r"\.afmap\.lock: cannot create the lock file "
                                            r"of the output folder \(Permission denied\)"):
            MappingRun(cfg, seq, done, progress=False).run()
    finally:
        os.chmod(done, 0o755)
    assert calls == []


# ---------------------------------------------------------------- 7. locks
HOLD = """
import sys, time
from afmap_core.locks import FolderLock
lock = FolderLock(sys.argv[1], "x").acquire()
print("held", flush=True)
time.sleep(float(sys.argv[2]))
"""


def _holder(path: Path, seconds: float) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(path), str(seconds)], cwd=REPO,
                         stdout=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert p.stdout.readline().strip() == "held"
    return p


def test_second_process_is_told_who_holds_the_run_folder_or_waits(seq, ckpt, tmp_path):
    from afmap_core.locks import LockedError
    from pipeline.mapping.mapping_run import MappingRun

    cfg = cfg_of(ckpt, **{"record.enabled": False})
    out = tmp_path / "run"
    holder = _holder(out / ".afmap.lock", 60)
    try:
        with pytest.raises(LockedError, match=rf"in use by process {holder.pid} on .*--wait"):
            MappingRun(cfg, seq, out, progress=False).run()
    finally:
        holder.kill()
        holder.wait()
    # A killed holder leaves its lock file, which blocks nobody; --wait waits for a live one.
    holder = _holder(out / ".afmap.lock", 1.5)
    t0 = time.monotonic()
    summary = MappingRun(cfg, seq, out, progress=False, wait=True).run()
    assert time.monotonic() - t0 > 1.0 and summary.frames == 8
    holder.wait()


GENERATE = """
import sys
from pipeline.data.sequence_spec import open_sequence
seq = open_sequence(sys.argv[1], cache_dir=sys.argv[2], progress=False, wait=True)
print(len(seq))
"""


def test_two_processes_generating_one_synthetic_sequence(tmp_path):
    from afmap_core.locks import FolderLock, LockedError
    from pipeline.data.sequence_spec import open_sequence

    spec = "synth:12:4:96x32"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [subprocess.Popen([sys.executable, "-c", GENERATE, spec, str(tmp_path)], cwd=REPO,
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert [o[0].strip() for o in outs] == ["4", "4"]
    # Without --wait the second one is told who generates it.
    lock = FolderLock(tmp_path / "seed13_96x32_f4_all.lock", "x").acquire()
    try:
        with pytest.raises(LockedError, match=r"synthetic cache entry is in use by process "
                                              rf"{os.getpid()}"):
            open_sequence("synth:13:4:96x32", cache_dir=tmp_path, progress=False)
    finally:
        lock.release()


# ---------------------------------------------------------------- 8. partial files, Ctrl-C, manifest
def test_resume_removes_partial_files_and_the_manifest_lists_every_process(seq, ckpt, tmp_path):
    from pipeline.mapping.mapping_run import MappingRun
    from pipeline.mapping.run_identity import code_sha256

    cfg = cfg_of(ckpt)
    out = tmp_path / "run"
    MappingRun(cfg, seq, out, progress=False, stop_after=3).run()
    # What a kill -9 leaves: an unfinished recording and half-written atomic files.
    (out / ".run.rrd.k1x2.partial.rrd").write_bytes(b"\0" * 1000)
    (out / "depth" / "fuse" / ".000004.png.ab12.png").write_bytes(b"\0" * 10)
    (out / ".metrics.json.zz.json").write_text("{")
    MappingRun(cfg, seq, out, progress=False).run()
    left = [p.name for p in out.rglob(".*") if p.name != ".afmap.lock"]
    assert left == [] and not (out / "run.incomplete.rrd").exists()
    m = json.loads((out / "manifest.json").read_text())
    assert m["identity"]["code_sha256"] == code_sha256()
    assert (m["git_commit"] is not None) == (REPO / ".git").exists()
    procs = m["processes"]
    assert [p["status"] for p in procs] == ["stopped", "complete"]
    assert [(p["frames_computed"], p["frames_resumed"]) for p in procs] == [(3, 0), (5, 3)]
    assert "depth" in procs[0]["timings_s"] and "export" in procs[1]["timings_s"]
    assert sorted(procs[1]["partial_files_removed"]) == [
        ".metrics.json.zz.json", ".run.rrd.k1x2.partial.rrd", "depth/fuse/.000004.png.ab12.png"]
    total = m["timings_s_all_processes"]
    assert total["depth"] == pytest.approx(procs[0]["timings_s"]["depth"]
                                           + procs[1]["timings_s"]["depth"])


CTRL_C = """
import sys
from afnet.sequence import SequenceDepthEstimator
from pipeline.cli import main
calls = []
real = SequenceDepthEstimator.estimate
def estimate(self, t, *a, **k):
    calls.append(t)
    if len(calls) == 4:
        raise KeyboardInterrupt
    return real(self, t, *a, **k)
SequenceDepthEstimator.estimate = estimate
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_and_prints_the_resume_command(seq, ckpt, cache, tmp_path):
    out = tmp_path / "run"
    args = ["run", "--sequence", SPEC, "--out", str(out), "--checkpoint", str(ckpt),
            "--quiet", "--set", "depth.threads=1"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    shutil.copytree(cache, tmp_path / "cache" / "synth")  # the CLI's cache is ./cache/synth
    r = subprocess.run([sys.executable, "-c", CTRL_C, *args], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 130, r.stderr
    assert "Traceback" not in r.stderr
    assert "Resume with:" in r.stderr and f"afmap run --sequence {SPEC} --out {out}" in r.stderr
    m = json.loads((out / "manifest.json").read_text())
    assert m["processes"][-1]["status"] == "interrupted"
    assert m["processes"][-1]["frames_computed"] == 3
    assert [p.name for p in out.rglob(".*") if p.name != ".afmap.lock"] == []
    r = cli(args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "frames 8 (3 resumed)" in r.stdout


def test_debug_shows_the_traceback(tmp_path):
    r = cli(["run", "--sequence", "synth:1:0", "--out", str(tmp_path / "o"), "--debug"],
            cwd=tmp_path)
    assert r.returncode != 0 and "Traceback" in r.stderr and "ConfigError" in r.stderr


def test_output_into_a_closed_pipe_stops_quietly(tmp_path):
    # `afmap info ... | head -1`: once the reader has gone, the command stops with 141
    # (128 + SIGPIPE, as cat does) and says nothing, not "error: Broken pipe".
    read, write = os.pipe()
    os.close(read)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    try:
        r = subprocess.run([sys.executable, "-m", "pipeline.cli", "info", "synth:999:5"],
                           cwd=tmp_path, env=env, stdout=write, stderr=subprocess.PIPE,
                           text=True, timeout=120)
    finally:
        os.close(write)
    assert (r.returncode, r.stderr) == (141, "")


def test_frame_range_outside_the_sequence_names_it():
    cfg = load(RunConfig, None, {"first_frame": 5, "last_frame": 40})
    with pytest.raises(DataError, match=r"seq/00: frames 5\.\.40 are not inside the sequence \(0\.\.11\)"):
        cfg.frame_ids(12, "seq/00")
    assert load(RunConfig, None, {"first_frame": 3}).frame_ids(6) == [3, 4, 5]
