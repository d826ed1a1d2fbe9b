"""Batches on Ray: the table of the sequential path, a lost worker, bad input.

One local Ray with 2 CPUs (so 2 worker processes run at once) for the module;
4 runs of 6-frame 160x48 synthetic sequences on ground-truth poses with a tiny
random model (the numbers do not need to be good, only identical).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="Ray is the optional 'batch' extra")

from configs.run import RunConfig  # noqa: E402
from configs.synth import SynthConfig  # noqa: E402

#: Minutes-scale module: left out of the fast tier (`make test-fast`).
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
SEEDS = (41, 42, 43, 44)
WORKER_PIDS: set[int] = set()  # every worker process seen, checked gone at the end


@pytest.fixture(scope="module")
def sequences(tmp_path_factory):
    from pipeline.data.synth import generate_sequence

    root = tmp_path_factory.mktemp("batch_synth")
    return [(f"synth{s}", generate_sequence(SynthConfig(seed=s, frames=6, width=160, height=48),
                                            root / str(s), "00", progress=False))
            for s in SEEDS]


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray of 2 CPUs, no dashboard; shut down (and its workers gone) at the end."""
    from pipeline.mapping.ray_workers import RayOptions, ray_session

    with ray_session(RayOptions(workers=2)) as (r, _):
        yield r
    assert not r.is_initialized()
    deadline = time.time() + 15
    while time.time() < deadline and any(_alive(p) for p in WORKER_PIDS):
        time.sleep(0.2)
    assert not [p for p in WORKER_PIDS if _alive(p)], "Ray worker processes left running"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purposes
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def _base(ckpt) -> RunConfig:
    # threads 1 on both paths: torch's reductions are the same on 1 thread everywhere. The
    # tiny random network's depth is seen from one frame each, so its map keeps its points
    # only with weight_threshold 0 (an empty map fails a run).
    return RunConfig.model_validate({"depth": {"checkpoint": str(ckpt), "threads": 1},
                                     "record": {"enabled": False},
                                     "tsdf": {"weight_threshold": 0.0}})


def _csv_rows(out: Path, labels) -> list[str]:
    rows = (out / "slam_table.csv").read_text().splitlines()
    return [rows[0]] + [r for r in rows[1:] if r.split(",")[0] in labels]


def _kill_one_running_run(out: Path, stop: threading.Event) -> dict:
    """Wait for a run that has finished a frame but not its export, and SIGKILL its worker.

    The worker is frozen (SIGSTOP) before its folder is looked at, so the run is
    provably mid-way when it is killed."""
    state_dir = out / "batch"
    while not stop.is_set():
        for f in sorted(state_dir.glob("*.json")) if state_dir.is_dir() else []:
            try:
                st = json.loads(f.read_text())
            except ValueError:
                continue
            if st.get("state") != "running":
                continue
            run_dir = out / "runs" / st["run"]
            if not any((run_dir / "confidence").glob("[0-9]*.npz")):
                continue
            try:
                os.kill(st["pid"], signal.SIGSTOP)
            except ProcessLookupError:
                continue
            if (run_dir / "metrics.json").exists():
                os.kill(st["pid"], signal.SIGCONT)
                continue
            frames = len(list((run_dir / "confidence").glob("[0-9]*.npz")))
            os.kill(st["pid"], signal.SIGKILL)
            return {"run": st["run"], "pid": st["pid"], "frames_before": frames}
        time.sleep(0.02)
    return {}


def test_batch_equals_sequential_and_a_killed_worker_is_resumed(
        sequences, tiny_checkpoint, local_ray, tmp_path):
    from pipeline.experiments.slam_table import run_slam_table
    from pipeline.mapping.batch import open_sequences
    from pipeline.mapping.ray_workers import RayOptions
    from pipeline.reports.slam_table import write_table_report

    base = _base(tiny_checkpoint)
    labels = [label for label, _ in sequences]
    seq_out = tmp_path / "sequential"
    seq_table = run_slam_table(sequences, ["gt"], seq_out, base, progress=False)
    write_table_report(seq_out, seq_table, sequences, base, ["test"])

    # On Ray, plus a sequence that does not exist: it fails its own run only.
    missing = ("no_such_seq", open_sequences([str(tmp_path / "nowhere")])[0][1])
    assert isinstance(missing[1], Exception)
    with_missing = sequences + [missing]
    ray_out = tmp_path / "ray"
    stop, killed = threading.Event(), {}
    killer = threading.Thread(target=lambda: killed.update(_kill_one_running_run(ray_out, stop)))
    killer.start()
    try:
        first = run_slam_table(with_missing, ["gt"], ray_out, base, progress=False,
                               ray=RayOptions(retries=0))
    finally:
        stop.set()
        killer.join()
    assert killed, "no run was caught mid-way to kill its worker"
    WORKER_PIDS.update(o.worker["pid"] for o in first.batch if o.worker)
    lost = [o for o in first.batch if o.state == "failed" and o.label != "no_such_seq"]
    assert [Path(o.run_dir).name for o in lost] == [killed["run"]]
    assert "worker" in lost[0].error and "rerun" in lost[0].error
    assert sum(o.state == "done" for o in first.batch) == 3
    # The model is loaded once per worker process, not once per run.
    loads: dict = {}
    for o in first.batch:
        if o.worker:
            loads[o.worker["pid"]] = loads.get(o.worker["pid"], 0) + (not o.worker["model_cached"])
    assert all(n <= 1 for n in loads.values()), loads
    assert any(o.worker.get("model_cached") for o in first.batch if o.worker)

    manifests = {n.name: (n / "manifest.json").read_bytes()
                 for n in (ray_out / "runs").iterdir() if n.name != killed["run"]}
    second = run_slam_table(with_missing, ["gt"], ray_out, base, progress=False,
                            ray=RayOptions(retries=0))
    WORKER_PIDS.update(o.worker["pid"] for o in second.batch if o.worker)
    states = {Path(o.run_dir).name: o for o in second.batch}
    redone = states.pop(killed["run"])
    assert redone.state == "done", redone.error
    assert {o.state for o in states.values() if o.label != "no_such_seq"} == {"skipped"}
    assert redone.resumed_frames >= killed["frames_before"] and redone.frames == 6
    # Only the killed run was touched: the others' manifests are byte for byte the same.
    for name, before in manifests.items():
        assert (ray_out / "runs" / name / "manifest.json").read_bytes() == before, name
    manifest = json.loads((ray_out / "runs" / killed["run"] / "manifest.json").read_text())
    assert manifest["complete"] and manifest["resumed"]

    # The missing sequence is a failed cell naming it; the table is the sequential one.
    bad = second.cells[("no_such_seq", "gt")]
    assert bad.error and "nowhere" in bad.error
    write_table_report(ray_out, second, with_missing, base, ["test"])
    report = (ray_out / "report.md").read_text()
    assert "no_such_seq / gt** failed" in report
    assert _csv_rows(ray_out, labels) == _csv_rows(seq_out, labels)
    for label in labels:
        a, b = seq_table.cells[(label, "gt")], second.cells[(label, "gt")]
        assert a.metrics["depth"] == b.metrics["depth"]


def test_unreachable_address_is_one_line(tmp_path):
    import socket

    with socket.socket() as s:  # a port on this machine that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # Ray's own connect would retry for minutes; the check before it answers at once
    # (a 5 s connect timeout), before any sequence is generated or opened.
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "batch", "--sequences", "synth:1:6:160x48",
         "--poses", "gt", "--out", str(tmp_path / "out"), "--address", f"127.0.0.1:{port}"],
        capture_output=True, text=True, cwd=tmp_path, timeout=60,
        env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"127.0.0.1:{port}" in lines[0] and "no Ray cluster" in lines[0]
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_noise_bench_on_ray_equals_sequential(sequences, tiny_checkpoint, local_ray):
    import torch

    from afnet.checkpoint import load_checkpoint
    from configs.run import DepthStageConfig
    from pipeline.experiments.noise_bench import run_noise_bench, run_noise_bench_on_ray
    from pipeline.mapping.ray_workers import RayOptions

    seqs = [seq for _, seq in sequences[:2]]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a worker of 1 CPU runs (Ray sets OMP_NUM_THREADS=1)
    try:
        model, _ = load_checkpoint(tiny_checkpoint)
        want = run_noise_bench(model.eval(), seqs, 2, progress=False)
    finally:
        torch.set_num_threads(threads)
    got = run_noise_bench_on_ray(DepthStageConfig(checkpoint=str(tiny_checkpoint)), seqs,
                                 RayOptions(), progress=False)
    assert got.as_dict() == want.as_dict()
