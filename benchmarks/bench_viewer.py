"""How long the web viewer takes to open a run's recording, and the recording's size per frame.

    nice -n 19 .venv/bin/python benchmarks/bench_viewer.py --frames 300
    nice -n 19 .venv/bin/python benchmarks/bench_viewer.py --tag before --set \
        jpeg_quality=null depth_encoding=float32 lidar_stride=4 map_every=10 map_max_points=150000

The recording: a real mapping run of a synthetic sequence (--source-frames,
default 20, at 320x96: the shipped network's own resolution, so its maps have
the size they have for full-resolution input too; ground-truth poses, the
shipped checkpoint) into runs/bench_viewer/run_f20, made once. Generating a
300-frame synthetic sequence takes half an hour on a busy 2-core machine, so
the 300-frame recording is that run replayed (`replay_recording`): its stored
frames (image, the three depths, the three confidences, the error against the
dense ground truth, the LiDAR scan, AbsRel, pose status) cycled through
`RunRecording` with the calls and the cadence of `afmap run` (trajectory every
frame, the map every record.map_every frames, thinned to record.map_max_points), each cycle
moved on along the path so the trajectory and the map grow as a longer drive's
would. Per frame it holds what a real run's recording holds. `--set KEY=VALUE` gives
the replay other `record.*` settings (RecordConfig: jpeg_quality, depth_encoding,
lidar_stride, map_every, map_max_points); each variant is its own file,
replay_f<frames>_<tag>.rrd.

Then, `--repeats` times: starts `afmap view --web`'s server on it, opens the
URL in a fresh headless Chromium (software GL, benchmarks/browser_checks.py, as
tests/test_review_browser.py does) and screenshots it until the map and the depth views
have drawn and two screenshots in a row agree (all data in). "Open" is the wall time from
starting the server to that screenshot; the server's start-up (ports
listening) and the page load are printed apart, with the machine's load
average, since software GL shares the CPUs with whatever else runs, and the CPU
seconds the browser's processes and the server used (on a loaded machine the
wall time follows the load; the CPU time is the viewer's own work).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def make_run(frames: int, seed: int, out: Path) -> Path:
    """A real mapping run of `frames` frames (made once; resumes when interrupted)."""
    from configs.run import RunConfig
    from pipeline.data.sequence_spec import open_sequence
    from pipeline.mapping.mapping_run import MappingRun

    seq = open_sequence(f"synth:{seed}:{frames}:320x96", cache_dir=REPO / "cache" / "synth")
    run_dir = out / f"run_f{frames}"
    if not (run_dir / "metrics.json").is_file():
        MappingRun(RunConfig(poses="gt"), seq, run_dir, progress=True).run()
    return run_dir


def replay_recording(run_dir: Path, frames: int, path: Path, record: dict | None = None) -> Path:
    """`frames` frames of the run in `run_dir` replayed into the recording `path` (module doc),
    with the `record.*` settings `record` (RecordConfig fields; the defaults otherwise)."""
    import json

    import numpy as np
    import open3d as o3d

    from afmap_core.geometry import resize_depth, resize_image, transform_points
    from afmap_core.kitti import KittiSequence
    from configs.run import RecordConfig
    from pipeline.mapping.recording import RunRecording
    from pipeline.mapping.run_outputs import RunFolder
    from slam_adapters.trajectory import read_kitti, read_status, status_path

    manifest = json.loads((run_dir / "manifest.json").read_text())
    metrics = json.loads((run_dir / "metrics.json").read_text())
    seq = KittiSequence(manifest["identity"]["sequence"])
    cam = metrics["camera"]
    rec_cfg = RecordConfig(**(record or {}))
    folder = RunFolder(run_dir)
    traj = read_kitti(run_dir / "poses.txt")
    status = read_status(status_path(run_dir / "poses.txt"), len(seq))
    n = len(seq)
    K_img = seq.calib.K(cam)
    size = folder.read_frame(0).d_fuse.shape[::-1]
    T_cam_cam0 = seq.calib.T_cam_cam0(cam)
    # Each cycle starts where the previous one ended (one more step of the last motion).
    step = traj.poses[-1][:3, 3] - traj.poses[-2][:3, 3]
    shift = traj.poses[-1][:3, 3] - traj.poses[0][:3, 3] + step
    pts = np.asarray(o3d.io.read_point_cloud(str(run_dir / "map.ply")).points, np.float32)
    per_frame = {r["frame"]: r for r in metrics["per_frame"]}
    poses_all = np.stack([traj.poses[i % n] for i in range(frames)])
    for i in range(frames):
        poses_all[i][:3, 3] += (i // n) * shift
    with RunRecording(path, recording_id=f"bench-viewer-{frames}",
                      **rec_cfg.recording_options()) as rec:
        source: dict[int, tuple] = {}          # the run's frames, read once
        for i in range(frames):
            t, cycle = i % n, i // n
            if t not in source:
                image, K = resize_image(seq.image(t, cam), K_img, size)
                depth = folder.read_frame(t)
                gt = resize_depth(seq.dense_depth(t, cam), size)
                err = np.where(gt > 0, np.abs(depth.d_fuse - gt), 0.0).astype(np.float32)
                source[t] = image, K, depth, err, seq.scan(t)[:: rec_cfg.lidar_stride, :3]
            image, K, depth, err, scan = source[t]
            T_w_cam0 = poses_all[i]
            T_w_velo = T_w_cam0 @ seq.calib.require_lidar()
            lidar = transform_points(T_w_velo, scan)
            time_s = float(i) * 0.1
            rec.log_frame(i, time_s, image=image, K=K, T_w_cam=T_w_cam0 @ np.linalg.inv(T_cam_cam0),
                          d_fuse=depth.d_fuse, d_single=depth.d_single, d_multi=depth.d_multi,
                          m_single=depth.M_single, m_multi=depth.M_multi, m_warp=depth.M_warp,
                          depth_error=err, lidar_points=lidar,
                          abs_rel=per_frame[t]["fuse"]["abs_rel"], status=int(status[t]))
            rec.log_trajectories(poses_all[: i + 1], poses_all, name="gt", index=i, time=time_s)
            if i % rec_cfg.map_every == 0 or i == frames - 1:
                grown = np.concatenate([pts + c * shift.astype(np.float32)
                                        for c in range(cycle + 1)])
                k = -(-len(grown) // rec_cfg.map_max_points)
                rec.log_map(i, grown[::k], time=time_s)
        rec.log_summary(f"# Replayed run\n\n{frames} frames of {run_dir} cycled "
                        "(benchmarks/bench_viewer.py)")
    return path


def _cpu_seconds() -> dict:
    """CPU seconds (user + system) used so far by this process's descendants: the browser's
    processes ("browser", all of them; of those "gpu_process", drawing with SwiftShader, and
    "renderer", the viewer's WebAssembly) and the viewer's server ("server"). On a loaded machine the wall time says how long a reviewer waits there; the CPU
    time says how much work the viewer did, which the load does not change much."""
    import psutil

    out = {"browser": 0.0, "gpu_process": 0.0, "renderer": 0.0, "server": 0.0}
    for proc in psutil.Process().children(recursive=True):
        try:
            t = proc.cpu_times()
            cmd = proc.cmdline()
        except psutil.Error:
            continue
        if "--serve-web" in cmd:
            out["server"] += t.user + t.system
        elif cmd and "chrom" in cmd[0]:
            out["browser"] += t.user + t.system
            for kind in ("gpu-process", "renderer"):
                if f"--type={kind}" in cmd:
                    out[kind.replace("-", "_")] += t.user + t.system
    return {k: round(v, 1) for k, v in out.items()}


def open_once(rrd: Path, shot: Path) -> dict:
    from benchmarks.browser_checks import find_browser, open_page, viewer_ready, wait_drawn
    from pipeline.mapping.viewer import serve_web

    sync_playwright, exe = find_browser()
    t0 = time.monotonic()
    with serve_web([rrd], log_dir=shot.parent) as viewer, sync_playwright() as p:
        t_serve = time.monotonic() - t0
        with open_page(p, exe) as page:
            t1 = time.monotonic()
            page.goto(viewer.url, timeout=300_000)
            t_page = time.monotonic() - t1
            # Longer than the test's limit: on a loaded machine a 300-frame open can take more.
            stats, _ = wait_drawn(page, shot, viewer_ready, timeout=1200.0, every=0.5)
            t_open = time.monotonic() - t0
            cpu = _cpu_seconds()
    return {"open_s": round(t_open, 2), "cpu_s": cpu, "server_start_s": round(t_serve, 2),
            "page_load_s": round(t_page, 2), "screenshot_stats": stats,
            "load_average": os.getloadavg(), "cpus": os.cpu_count()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300, help="frames of the replayed recording")
    ap.add_argument("--source-frames", type=int, default=20, help="frames of the real run")
    ap.add_argument("--source-run", default=None,
                    help="replay this complete run folder instead of making one")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_viewer"))
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="record.* settings of the replayed recording (RecordConfig fields, "
                         "e.g. jpeg_quality=null depth_encoding=float32 lidar_stride=4); "
                         "the defaults otherwise")
    ap.add_argument("--tag", default=None,
                    help="name of this variant's recording (replay_f<frames>_<tag>.rrd)")
    args = ap.parse_args()
    import yaml

    record = {}
    for item in args.set:
        key, _, value = item.partition("=")
        record[key.removeprefix("record.")] = yaml.safe_load(value)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    src = Path(args.source_run) if args.source_run else make_run(args.source_frames, args.seed, out)
    args.source_frames = json.loads((src / "metrics.json").read_text())["frames"]
    tag = args.tag or ("_".join(f"{k}-{v}" for k, v in record.items()) or "default")
    rrd = out / f"replay_f{args.frames}_{tag}.rrd"
    if not rrd.is_file():
        t0 = time.monotonic()
        replay_recording(src, args.frames, rrd, record)
        print(f"replayed {args.frames} frames in {time.monotonic() - t0:.1f} s")
    size = rrd.stat().st_size
    src_size = (src / "run.rrd").stat().st_size
    result = {"frames": args.frames, "record": record, "rrd": str(rrd), "rrd_bytes": size,
              "rrd_mib_per_frame": round(size / 2**20 / args.frames, 3),
              "source_run_frames": args.source_frames,
              "source_rrd_mib_per_frame": round(src_size / 2**20 / args.source_frames, 3),
              "opens": []}
    print(f"{rrd}: {size / 2**20:.1f} MiB, {size / 2**10 / args.frames:.0f} KiB per frame "
          f"(the real {args.source_frames}-frame run: {src_size / 2**10 / args.source_frames:.0f}"
          " KiB per frame)")
    for i in range(args.repeats):
        r = open_once(rrd, out / f"viewer_f{args.frames}_{tag}_{i}.png")
        result["opens"].append(r)
        print(f"open {i}: {r['open_s']:.1f} s (server {r['server_start_s']:.1f} s, page "
              f"{r['page_load_s']:.1f} s; CPU: browser {r['cpu_s']['browser']:.1f} s (GPU process "
              f"{r['cpu_s'].get('gpu_process', 0):.1f}, renderer {r['cpu_s'].get('renderer', 0):.1f}), server "
              f"{r['cpu_s']['server']:.1f} s), load average {r['load_average'][0]:.1f} on "
              f"{r['cpus']} CPUs", flush=True)
    (out / f"bench_viewer_f{args.frames}_{tag}.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
