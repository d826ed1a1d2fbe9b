"""What several `afmap` commands share, so that no command module imports another.

- the run config of a command line (`afmap run`, `depth`, `eval`, and the pose options that
  `demo` and `table` route the same way): `run_config`, `config_with_pose_options`,
  `split_pose_settings`;
- the summaries they print: a mapping run's (`print_run_summary`, `afmap run` and `afmap
  demo`), the line of a sequence adaptation (`adaptation_line`, runs and `afmap depth`) and
  the columns of a depth-metrics row (`METRIC_HEADER`, `metric_columns`, `afmap depth` and
  `afmap eval`);
- the SLAM-pose table of `afmap table` and `afmap batch`: their run (`run_table`, whose
  typed parameters are both commands' options; `with_options_of` gives them to batch).

Like the commands, this module imports the stages that pull torch, rerun or ray inside the
functions that use them (docs/layout.md, "Imports").
"""
from __future__ import annotations

import inspect
import sys
import time
import typing
from pathlib import Path
from typing import Annotated, Callable, TypeVar

import typer

from configs.loading import (config_name, config_source, load_data, parse_settings, set_dotted,
                             validate)
from configs.poses import pose_config_items, pose_option_overrides
from configs.run import RunConfig
from pipeline.cli import options
from pipeline.data.sequence_spec import open_sequence
from pipeline.mapping.batch import open_sequences
from pipeline.mapping.ray_workers import ray_options
from pipeline.reports.batch import write_batch_summary

F = TypeVar("F", bound=Callable)


# ---------------------------------------------------------------- the run config
def split_pose_settings(over: dict) -> tuple[dict, list]:
    """(the run-config settings, the `poses.*` ones as configs.poses items)."""
    rest = {k: v for k, v in over.items() if not k.startswith("poses.")}
    items = [(k.removeprefix("poses."), v, f"--set {k}={v!r}") for k, v in over.items()
             if k.startswith("poses.")]
    return rest, items


def config_with_pose_options(path, over: dict, pose_items: list, poses_config: str | None,
                             sources: list[str] | None = None):
    """RunConfig of YAML `path` with `over`, and the pose options of `poses_config` and
    `pose_items` routed to `sources` (default: the config's own pose source)."""

    items = (pose_config_items(poses_config, sources) if poses_config else []) + pose_items
    # One pass: the file and the overrides are read once; the pose options go to the
    # sources given, else to the pose source that the line or the file names (the default
    # otherwise), and the whole config validates once.
    data = load_data(RunConfig, path, over)
    if items:
        if sources is None:
            poses = data.get("poses", RunConfig.model_fields["poses"].default)
            sources = [poses if isinstance(poses, str) else RunConfig.model_fields["poses"].default]
        for key, value in pose_option_overrides(sources, items).items():
            set_dotted(data, key, value, f"setting {key!r}")
    return validate(RunConfig, data, config_source(RunConfig, path), config_name(RunConfig))


def run_config(*, config: str | None, settings: list[str], poses_config: str | None,
               poses: str | None = None, checkpoint: str | None = None,
               fusion: str | None = None, camera: int | None = None, adapt: bool = False,
               precision: str | None = None) -> RunConfig:
    """The run config of `afmap run`, `afmap depth` and `afmap eval`'s options: --config,
    --set, the pose options and the flags (--poses, --checkpoint, --fusion, --camera,
    --adapt, --precision; None or False: not given)."""
    over, pose_items = split_pose_settings(parse_settings(settings))
    for key, value in (("poses", poses), ("depth.checkpoint", checkpoint),
                       ("depth.fusion", fusion), ("depth.camera", camera),
                       ("depth.precision", precision)):
        if value is not None:
            over[key] = value
    if adapt:
        over["adapt.enabled"] = True
    return config_with_pose_options(config, over, pose_items, poses_config)


# ---------------------------------------------------------------- summaries
def print_run_summary(summary) -> None:
    """A mapping run's summary (`pipeline.mapping.mapping_run.RunSummary`): frames, timings,
    depth and trajectory metrics, the adaptation, the files it wrote."""
    m = summary.metrics
    print(f"frames {summary.frames} ({summary.resumed_frames} resumed)")
    print("timings " + ", ".join(f"{k} {v:.1f} s" for k, v in summary.timings.items()))
    if m.get("depth"):
        for b, v in m["depth"].items():
            if v["frames"]:
                print(f"AbsRel {b:6s} {v['abs_rel']:.4f}  (RMSE {v['rmse']:.3f} m, "
                      f"a1 {v['a1']:.3f}, {v['frames']} frames)")
    if m.get("trajectory"):
        print(f"ATE {m['trajectory']['ate']['rmse']:.3f} m")
    if m.get("adaptation"):
        print(adaptation_line(m["adaptation"]))
    print(f"map      {summary.paths.get('map')} ({summary.map_points} points)")
    print(f"mesh     {summary.paths.get('mesh')} ({summary.mesh_triangles} triangles)")
    print(f"recording {summary.paths.get('recording')}")
    print(f"metrics  {summary.paths.get('metrics')}")


def adaptation_line(a: dict) -> str:
    """One line of a run's sequence adaptation (metrics.json's `adaptation`)."""
    if not a["steps"] and not a.get("resumed"):
        return f"adapted  not at all: {a['stopped']} (adapt.min_parallax_m); the network as it was"
    how = "read back from adapted.pt" if a.get("resumed") else f"{a['seconds']:.0f} s"
    line = f"adapted  {a['steps']} steps ({how})"
    if a.get("before") and a.get("after") and a["before"]["fuse"]["frames"]:
        line += (f"; fused AbsRel on frames {a['compared_frames']}: "
                 f"{a['before']['fuse']['abs_rel']:.4f} -> {a['after']['fuse']['abs_rel']:.4f}")
    return line


#: The heads of `metric_columns`, aligned with them.
METRIC_HEADER = (f"{'AbsRel':>7s} {'SqRel':>7s} {'RMSE':>7s} {'RMSElog':>7s} "
                 f"{'a1':>6s} {'a2':>6s} {'a3':>6s}")


def metric_columns(v: dict) -> str:
    """AbsRel, SqRel, RMSE, RMSElog and delta 1-3 of a depth-metrics dict, as the columns of
    the tables `afmap depth` and `afmap eval` print under `METRIC_HEADER`."""
    return (f"{v['abs_rel']:7.4f} {v['sq_rel']:7.4f} {v['rmse']:7.3f} {v['rmse_log']:7.4f} "
            f"{v['a1']:6.3f} {v['a2']:6.3f} {v['a3']:6.3f}")


# ---------------------------------------------------------------- afmap table and batch
#: The pose sources of the table by default.
TABLE_SOURCES = ["gt", "orb-stereo", "orb-mono", "kiss-icp"]
TableOut = options.out("report folder")
Record = Annotated[bool, typer.Option("--record", help="also write each run's rerun recording")]


def run_table(sequences: options.SequenceList, out: TableOut,
              poses: options.PoseList = TABLE_SOURCES, config: options.Config = None,  # noqa: B006
              checkpoint: options.Checkpoint = None, camera: options.Camera = None,
              settings: options.Settings = [], poses_config: options.PosesConfig = None,  # noqa: B006
              record: Record = False, print_config: options.PrintConfig = False,
              quiet: options.Quiet = False, ray: options.Ray = False,
              address: options.Address = None, cpus_per_run: options.CpusPerRun = 1.0,
              gpus_per_run: options.GpusPerRun = 0.0, workers: options.Workers = None,
              retries: options.Retries = 1) -> int:
    """`afmap table` (and `afmap batch`, with ray): every run, then the table's report
    printed; 1 when a run failed. Its typed parameters are both commands' options (batch's
    less --ray, by `with_options_of`), so the two cannot drift apart."""
    base = table_config(config=config, settings=settings, poses_config=poses_config,
                        sources=poses, record=record, checkpoint=checkpoint, camera=camera)
    if print_config:
        return options.print_config(base)
    from pipeline.experiments.slam_table import run_slam_table
    from pipeline.reports.slam_table import write_table_report

    ray_run = ray_options(ray=ray, address=address, cpus_per_run=cpus_per_run,
                          gpus_per_run=gpus_per_run, workers=workers, retries=retries)
    if ray_run is None:
        seqs = [(s, open_sequence(s, progress=not quiet)) for s in sequences]
    else:  # on Ray a sequence that cannot be opened fails its own runs only
        seqs = open_sequences(sequences, progress=not quiet)
    out = Path(out)
    t0 = time.perf_counter()
    table = run_slam_table(seqs, poses, out, base, progress=not quiet, ray=ray_run)
    if table.batch is not None:
        write_batch_summary(out, table.batch, ray_run, time.perf_counter() - t0, sys.argv)
    report = write_table_report(out, table, seqs, base, sys.argv)
    print(report.read_text())
    failed = [(label, source) for (label, source), cell in table.cells.items() if cell.error]
    if failed:  # the table is written, but it is not whole: say so and exit 1 (as afmap batch)
        print(f"{len(failed)} of {len(table.cells)} runs failed: "
              + ", ".join(f"{label} / {source}" for label, source in failed)
              + f" (their reasons are in {report})", file=sys.stderr)
        return 1
    return 0


def with_options_of(template: Callable, drop: tuple[str, ...] = ()) -> Callable[[F], F]:
    """A decorator giving a command function `template`'s typed parameters, less those named
    in `drop`, as the signature typer reads (the function takes them as **params)."""
    hints = typing.get_type_hints(template, include_extras=True)
    signature = inspect.signature(template)

    def give(fn: F) -> F:
        fn.__signature__ = signature.replace(parameters=[
            p.replace(annotation=hints[p.name]) for p in signature.parameters.values()
            if p.name not in drop], return_annotation=hints.get("return", int))
        fn.__annotations__ = {k: v for k, v in hints.items() if k not in drop}
        return fn

    return give


def table_config(*, config: str | None, settings: list[str], poses_config: str | None,
                 sources: list[str], record: bool, checkpoint: str | None,
                 camera: int | None) -> RunConfig:
    """The run config of every run of the table (its pose options routed to `sources`)."""
    over, pose_items = split_pose_settings(parse_settings(settings))
    over["record.enabled"] = record
    if checkpoint:
        over["depth.checkpoint"] = checkpoint
    if camera is not None:
        over["depth.camera"] = camera
    return config_with_pose_options(config, over, pose_items, poses_config, sources=sources)
