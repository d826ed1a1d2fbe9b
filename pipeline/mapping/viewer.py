"""Opening runs' recordings in rerun's viewer (`afmap view`'s library).

`find_recordings` finds the recordings a command line names: run folders (their run.rrd),
`.rrd` files, or report folders holding runs (`runs/*/run.rrd` of `afmap table --record`,
`run/run.rrd` of `afmap demo`), and says why a run folder has none (its manifest: the run
failed, did not finish, or did not record). Every run opens as its own recording, laid out
by the review blueprint it carries (pipeline/mapping/recording_layout.py). With two runs or more,
`write_comparison` writes one more recording, "afmap-compare" in the viewer's recordings
list, that puts them side by side: every run's final map and trajectory with the ground
truth in one 3D view, and one 3D view per run (monocular trajectories and their maps
Sim(3)-aligned to the ground truth, since their scale is their own); `recordings_to_open`
gives the runs' recordings and, for several runs, the comparison.

`viewer_executable` is the rerun viewer binary (the native viewer); `serve_web` starts
rerun's web viewer over HTTP (the recordings go to it through rerun's gRPC proxy) and hands
back a `WebViewer` with the URL to open, stopped on leaving its `with`. `open_runs` is the
whole of `afmap view`.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from afmap_core.errors import AfmapError, DataError
from pipeline.mapping.recording_reader import check_recording, read_final_geometry, rerun_executable
from pipeline.mapping.run_outputs import RunFolder
from slam_adapters.metrics import umeyama

COMPARE_APP_ID = "afmap-compare"
#: Each run's final map in the comparison is thinned to at most this many points.
COMPARE_MAP_POINTS = 60_000
#: Run colours in the comparison (trajectory, tinted map); the ground truth is green.
RUN_COLOURS = [(230, 90, 30), (40, 120, 230), (200, 40, 160), (230, 200, 30), (30, 200, 200),
               (140, 80, 30)]
GROUND_TRUTH_COLOUR = (40, 200, 80)


# ------------------------------------------------------------------ finding recordings
@dataclass
class RunRecordingFile:
    label: str
    rrd: Path

    @property
    def run_dir(self) -> Path:
        return self.rrd.parent


def find_recordings(paths: list[str | Path]) -> list[RunRecordingFile]:
    """The recordings named by `paths` (run folders, .rrd files, report folders), in order."""
    found: list[Path] = []
    for arg in paths:
        p = Path(arg)
        if p.is_file():
            if p.suffix != ".rrd":
                raise DataError("not a rerun recording: expected a .rrd file or a run folder", p)
            found.append(p)
        elif p.is_dir():
            if RunFolder(p).recording_path.is_file():
                found.append(RunFolder(p).recording_path)
            else:
                inside = sorted(p.glob("runs/*/run.rrd")) + sorted(p.glob("run/run.rrd"))
                if not inside:
                    raise DataError(f"no run.rrd here nor in runs/*/ or run/{_why_no_rrd(p)}", p)
                found.extend(inside)
        else:
            raise DataError("no such run folder or recording", p)
    seen, out = set(), []
    for rrd in found:
        key = rrd.resolve()
        if key not in seen:
            seen.add(key)
            out.append(rrd)
    labels = [r.parent.name if r.name == "run.rrd" else r.stem for r in out]
    if len(set(labels)) < len(labels):       # e.g. two demos' run/: name the parent too
        labels = [f"{r.parent.parent.name}/{lab}" for r, lab in zip(out, labels)]
    return [RunRecordingFile(lab, r) for lab, r in zip(labels, out)]


def _why_no_rrd(run_dir: Path) -> str:
    """Why a run folder has no run.rrd, from its manifest: the run failed or did not finish
    (its last process's status), or it did not record; "" for a folder without a manifest."""
    try:
        manifest = json.loads(RunFolder(run_dir).manifest_path.read_text())
    except (OSError, ValueError):
        return ""
    if not isinstance(manifest, dict):
        return ""
    last = (manifest.get("processes") or [{}])[-1]
    status = str(last.get("status", ""))
    partial = (" (run.incomplete.rrd holds what it logged)"
               if RunFolder(run_dir).incomplete_recording_path.is_file() else "")
    if not manifest.get("complete") and status.startswith("failed"):
        error = f": {last['error']}" if last.get("error") else ""
        return (f": the run failed (manifest.json: {status}{error}); fix that and run it "
                f"again{partial}")
    if not manifest.get("complete"):
        return (f": the run did not finish (manifest.json: {status or 'not complete'}); run "
                f"it again to resume{partial}")
    record = ((manifest.get("identity") or {}).get("config") or {}).get("record") or {}
    if record.get("enabled") is False:
        return " (the run was made with record.enabled=false)"
    return " (the run was made without a recording, e.g. afmap table without --record)"


# ------------------------------------------------------------------ comparison recording
def _is_metric(run_dir: Path) -> bool:
    """False for a monocular run (its metrics.json says so); True otherwise."""
    try:
        m = json.loads(RunFolder(run_dir).metrics_path.read_text())
    except (OSError, ValueError):
        return True
    return bool((m.get("trajectory") or {}).get("metric", True))


def write_comparison(runs: list[RunRecordingFile], path: Path) -> Path:
    """A recording of every run's final map and trajectory, side by side (see module doc)."""
    rec = rr.RecordingStream(application_id=COMPARE_APP_ID)
    rec.save(path)
    rec.log("/", rr.ViewCoordinates.RDF, static=True)
    gt_logged = False
    views = []
    lines = ["# Runs compared", "", "| run | trajectory | points shown | aligned |",
             "|---|---|---|---|"]
    for i, run in enumerate(runs):
        geo = read_final_geometry(run.rrd)
        colour = RUN_COLOURS[i % len(RUN_COLOURS)]
        base = f"runs/{_entity_name(run.label)}"
        S = np.eye(4)
        aligned = "no (metric, same world frame)"
        est = next(iter(geo.trajectories.values()), None)
        if est is not None and geo.ground_truth is not None and not _is_metric(run.run_dir) \
                and len(est) == len(geo.ground_truth) and len(est) >= 3:
            S = umeyama(est, geo.ground_truth, with_scale=True)
            aligned = "Sim(3) to the ground truth (monocular scale)"
        if geo.ground_truth is not None and not gt_logged:
            rec.log("ground_truth", rr.LineStrips3D([geo.ground_truth.astype(np.float32)],
                                                    colors=[GROUND_TRUTH_COLOUR],
                                                    radii=rr.Radius.ui_points(2.5)), static=True)
            gt_logged = True
        for name, c in geo.trajectories.items():
            c = (c @ S[:3, :3].T + S[:3, 3]).astype(np.float32)
            rec.log(f"{base}/trajectory/{_entity_name(name)}",
                    rr.LineStrips3D([c], colors=[colour], radii=rr.Radius.ui_points(2.5)),
                    static=True)
        n_pts = 0
        if geo.map_points is not None and len(geo.map_points):
            step = -(-len(geo.map_points) // COMPARE_MAP_POINTS)
            pts = geo.map_points[::step].astype(np.float64) @ S[:3, :3].T + S[:3, 3]
            pts = pts.astype(np.float32)
            n_pts = len(pts)
            cols = geo.map_colours[::step] if geo.map_colours is not None else None
            rec.log(f"{base}/map", rr.Points3D(pts, colors=cols, radii=rr.Radius.ui_points(1.5)),
                    static=True)
            rec.log(f"{base}/map_tinted", rr.Points3D(pts, colors=[colour],
                                                      radii=rr.Radius.ui_points(1.5)), static=True)
        lines.append(f"| {run.label} | {', '.join(geo.trajectories) or 'none'} | {n_pts} | "
                     f"{aligned} |")
        views.append(rrb.Spatial3DView(
            name=f"{run.label}: map and trajectory", origin="/",
            contents=["+ /ground_truth", f"+ /{base}/**", f"- /{base}/map_tinted"]))
    lines += ["", "Green: ground truth. In the overlay each run's map is tinted in its "
                  "trajectory's colour; the per-run views show the map's own colours."]
    rec.log("summary", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
            static=True)
    overlay = rrb.Spatial3DView(name="All runs: trajectories and maps", origin="/",
                                contents=["+ /ground_truth", "+ /runs/**", "- /runs/*/map"])
    blueprint = rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(overlay, rrb.TextDocumentView(name="Runs compared", origin="/summary"),
                           column_shares=[3, 1]),
            rrb.Grid(*views, grid_columns=min(len(views), 3), name="Each run"),
            row_shares=[1, 1]),
        rrb.BlueprintPanel(state="expanded"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"))
    rec.send_blueprint(blueprint, make_active=True, make_default=True)
    rec.flush()
    rec.disconnect()
    return path


def _entity_name(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text) or "run"


# ------------------------------------------------------------------ viewers
def viewer_executable() -> str:
    """The rerun viewer binary (rerun_cli's own, so stopping it stops the viewer itself)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    except ImportError:
        pass
    exe = rerun_executable()
    if exe is None:
        raise AfmapError("the rerun viewer is not installed: pip install 'rerun-sdk>=0.41,<0.42'")
    return exe


def free_port(bind: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((bind, 0))
        return s.getsockname()[1]


def _port_open(host: str, port: int) -> bool:
    with contextlib.suppress(OSError), socket.create_connection((host, port), timeout=0.5):
        return True
    return False


@dataclass
class WebViewer:
    """A running `rerun --serve-web` of some recordings; `url` opens them in a browser."""

    process: subprocess.Popen
    url: str
    web_port: int
    grpc_port: int
    log_path: Path

    def stop(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()

    def __enter__(self) -> "WebViewer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def web_url(host: str, web_port: int, grpc_port: int) -> str:
    proxy = f"rerun+http://{host}:{grpc_port}/proxy"
    return f"http://{host}:{web_port}/?url={urllib.parse.quote(proxy, safe='')}"


def serve_web(rrds: list[Path], web_port: int = 0, grpc_port: int = 0,
              bind: str = "127.0.0.1", log_dir: Path | None = None,
              timeout: float = 60.0) -> WebViewer:
    """Start rerun's web viewer and gRPC proxy for `rrds`; return once both listen.

    Port 0 picks a free one. The proxy keeps every message for late browsers: its
    memory limit is set above the recordings' size so none is dropped.
    """
    host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
    web_port = web_port or free_port(host)
    grpc_port = grpc_port or free_port(host)
    for port, what in ((web_port, "--port"), (grpc_port, "--grpc-port")):
        if _port_open(host, port):
            raise AfmapError(f"port {port} on {host} is in use (another viewer?); choose "
                             f"another with {what}, or 0 for a free one")
    total = sum(Path(r).stat().st_size for r in rrds)
    memory = max(1 << 30, int(total * 1.5) + (256 << 20))
    log_dir = Path(log_dir or tempfile.gettempdir())
    log_path = log_dir / f"afmap_view_{web_port}.log"
    cmd = [viewer_executable(), "--serve-web", "--bind", bind, "--web-viewer-port",
           str(web_port), "--port", str(grpc_port), "--server-memory-limit", f"{memory >> 20}MiB",
           *[str(r) for r in rrds]]
    env = dict(os.environ, RERUN_ANALYTICS="0")
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
    viewer = WebViewer(proc, web_url(host, web_port, grpc_port), web_port, grpc_port, log_path)
    deadline = time.monotonic() + timeout
    while not (_port_open(host, web_port) and _port_open(host, grpc_port)):
        if proc.poll() is not None:
            tail = log_path.read_text(errors="replace").strip().splitlines()[-1:]
            raise AfmapError(f"the web viewer stopped at start (exit {proc.returncode}): "
                             f"{' '.join(tail) or 'no output'}; log {log_path}")
        if time.monotonic() > deadline:
            viewer.stop()
            raise AfmapError(f"the web viewer did not listen on ports {web_port}/{grpc_port} "
                             f"within {timeout:.0f} s; log {log_path}")
        time.sleep(0.1)
    return viewer


def recordings_to_open(runs: list[RunRecordingFile], compare: bool, tmp: Path) -> list[Path]:
    """The runs' recordings, then the comparison when there are several runs."""
    rrds = [r.rrd for r in runs]
    if compare and len(runs) > 1:
        rrds.append(write_comparison(runs, tmp / "compare.rrd"))
    return rrds


# ------------------------------------------------------------------ afmap view
def open_runs(paths: list[str | Path], web: bool = False, port: int = 9090,
              grpc_port: int = 9876, bind: str = "127.0.0.1", compare: bool = True) -> int:
    """`afmap view`: every recording that `paths` name, checked, in one native viewer (or,
    `web`, rerun's web viewer served over HTTP until Ctrl-C), with the side-by-side
    comparison for several runs unless not `compare`. Prints each recording and the URL;
    returns the viewer's exit status."""
    runs = find_recordings(paths)
    for r in runs:
        check_recording(r.rrd)  # a damaged file is one line here, not a viewer's puzzle
        print(f"{r.label}: {r.rrd}")
    if len(runs) > 1 and compare:
        print(f"side by side: the recording {COMPARE_APP_ID!r} in the viewer's recordings list")
    tmp = Path(tempfile.mkdtemp(prefix="afmap_view_"))
    try:
        rrds = recordings_to_open(runs, compare, tmp)
        if not web:
            return subprocess.call([viewer_executable(), *[str(r) for r in rrds]])
        # A SIGTERM (timeout, a supervisor) leaves through the `with`, which stops the viewer.
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
        with serve_web(rrds, port, grpc_port, bind, log_dir=tmp) as viewer:
            print(f"web viewer: {viewer.url}", flush=True)
            print("open it in a browser; Ctrl-C stops the viewer", flush=True)
            try:
                return viewer.process.wait()
            except KeyboardInterrupt:
                return 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
