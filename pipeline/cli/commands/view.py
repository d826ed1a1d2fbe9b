"""`afmap view`: open runs' recordings in rerun's viewer, native or in the browser.

    afmap view RUN_DIR [RUN_DIR ...] [--web]

Each RUN_DIR is a run folder (its run.rrd), a `.rrd` file, or a report folder
holding runs (`runs/*/run.rrd` of `afmap table --record`, `run/run.rrd` of
`afmap demo`). Every run opens as its own recording, laid out by the review
blueprint it carries (pipeline/mapping/recording_layout.py). With two runs or more, one more
recording, "afmap-compare" in the viewer's recordings list, puts them side by
side: every run's final map and trajectory with the ground truth in one 3D
view, and one 3D view per run (monocular trajectories and their maps
Sim(3)-aligned to the ground truth, since their scale is their own). It is written to a temporary folder and
removed when the viewer closes.

`--web` serves rerun's web viewer over HTTP (the recordings go to it through
rerun's gRPC proxy) and prints the URL to open; Ctrl-C stops it.

Finding the recordings, the comparison and the viewers are pipeline/mapping/viewer.py's;
this module is the command.
"""
from __future__ import annotations

from typing import Annotated

import typer

from pipeline.cli import options

HELP = ("Open the rerun recording (run.rrd) of each RUN_DIR in one viewer, each as its own "
        "recording laid out for review: the 3D map with the estimated and ground-truth "
        "trajectories and the camera, the image, the three depth maps, the confidences and the "
        "depth error, AbsRel and pose status over time, the run's summary. With several runs "
        "(e.g. one per pose source of a table) a comparison recording shows their trajectories "
        "and maps side by side. RUN_DIR: a run folder, a .rrd file, or a report folder with "
        "runs/*/run.rrd. It only reads runs and has no config: no --config, --set or "
        "--print-config here.")

Runs = Annotated[list[str], typer.Argument(
    metavar="RUN_DIR...", help="run folder, .rrd file, or report folder with runs inside")]
Web = Annotated[bool, typer.Option(
    "--web", help="serve the web viewer over HTTP and print its URL instead of opening the "
                  "native viewer")]
Port = Annotated[int, typer.Option(
    "--port", help="HTTP port of the web viewer (--web; 0 = a free one)")]
GrpcPort = Annotated[int, typer.Option(
    "--grpc-port", help="port of the gRPC proxy that streams the recordings (--web; 0 = a "
                        "free one)")]
Bind = Annotated[str, typer.Option(
    "--bind", help="address to listen on (--web; 127.0.0.1 is this machine only; 0.0.0.0 lets "
                   "others on the network connect)")]
NoCompare = Annotated[bool, typer.Option(
    "--no-compare", help="do not add the side-by-side comparison recording of several runs")]


def register(app: typer.Typer) -> None:
    app.command("view", help=HELP,
                epilog="Example: afmap view out/table/runs/00_gt out/table/runs/00_orb-mono --web",
                short_help="open runs' recordings in rerun's viewer (native, or --web in the "
                           "browser)")(options.deferred(command))


def command(runs: Runs, web: Web = False, port: Port = 9090, grpc_port: GrpcPort = 9876,
            bind: Bind = "127.0.0.1", no_compare: NoCompare = False) -> int:
    from pipeline.mapping.viewer import open_runs  # rerun: `afmap --help` must not load it

    return open_runs(runs, web=web, port=port, grpc_port=grpc_port, bind=bind,
                     compare=not no_compare)
