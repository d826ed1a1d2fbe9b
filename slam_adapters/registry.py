"""Pose sources by name: `get_pose_source(spec, **options)`.

spec is one of `gt`, `orb-stereo`, `orb-mono`, `kiss-icp` or `file:PATH`.
options are the fields of the source's config model (`configs.poses`), e.g.
`get_pose_source("orb-mono", scale_policy="ground-height")`, or `config=` a
ready model. Adding a source is adding a module and one line here.
"""
from __future__ import annotations

from typing import Callable

from pydantic import BaseModel, ValidationError

from afmap_core.errors import ConfigError
from configs.poses import (FileSourceConfig, KissIcpSourceConfig, MonoOrbConfig, PoseSourceOptions,
                           StereoOrbConfig)
from slam_adapters.base import PoseSource
from slam_adapters.ground_truth import GroundTruthSource
from slam_adapters.lidar_odometry import KissIcpSource
from slam_adapters.orb_mono import MonoOrbSource
from slam_adapters.orb_stereo import StereoOrbSource
from slam_adapters.trajectory_file import TrajectoryFileSource


def _gt(cfg):
    return GroundTruthSource()


def _stereo(cfg):
    return StereoOrbSource(cfg)


def _mono(cfg):
    return MonoOrbSource(cfg)


def _kiss(cfg):
    return KissIcpSource(cfg)


def _file(cfg):
    return TrajectoryFileSource(cfg)


# name -> (config model or None, factory, one-line description)
SOURCES: dict[str, tuple[type[BaseModel] | None, Callable, str]] = {
    "gt": (None, _gt, "the sequence's ground truth (poses/NN.txt)"),
    "orb-stereo": (StereoOrbConfig, _stereo, "stereo ORB visual odometry on cams 0/1 (ORB2)"),
    "orb-mono": (MonoOrbConfig, _mono, "monocular ORB visual odometry on cam 0 (ORB1)"),
    "kiss-icp": (KissIcpSourceConfig, _kiss, "kiss-icp LiDAR odometry on velodyne/ scans"),
    "file": (FileSourceConfig, _file, "file:PATH, a KITTI or TUM trajectory file"),
}


def available_sources() -> list[str]:
    return [n if n != "file" else "file:PATH" for n in SOURCES]


def _errors(exc: ValidationError) -> str:
    return "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'options'}: {e['msg']}"
                     for e in exc.errors())


def get_pose_source(spec: str, config: BaseModel | None = None, **options) -> PoseSource:
    """The pose source named by `spec`, configured by `config` or keyword `options`."""
    name, sep, arg = spec.partition(":")
    if name not in SOURCES or (name == "file") != bool(sep):
        raise ConfigError(f"unknown pose source {spec!r}; expected one of "
                          f"{', '.join(available_sources())}")
    model, factory, _desc = SOURCES[name]
    if model is None:
        if options or config is not None:
            raise ConfigError(f"pose source {name!r} takes no options; got "
                              f"{', '.join(options) or type(config).__name__}")
        return factory(None)
    if name == "file":
        if not arg:
            raise ConfigError("pose source 'file:' needs a path, e.g. file:results/00.txt")
        options = {"path": arg, **options}
    if config is not None and not isinstance(config, model):
        raise ConfigError(f"pose source {name!r} takes a {model.__name__}; got "
                          f"{type(config).__name__}")
    if config is None or options:
        base = {} if config is None else config.model_dump()
        try:
            config = model.model_validate({**base, **options})
        except ValidationError as exc:
            raise ConfigError(f"options of pose source {name!r}: {_errors(exc)}") from None
    return factory(config)


def configured_pose_source(spec: str, pose_options: PoseSourceOptions | None = None) -> PoseSource:
    """The pose source `spec` with its options from a run config's `pose_options` (the
    defaults when None): how a run, an export and an evaluation build theirs."""
    options = {} if pose_options is None else pose_options.options_for(spec)
    return get_pose_source(spec, **options)
