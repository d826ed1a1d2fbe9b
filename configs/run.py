"""Typed configuration of `afmap run` (the mapping run), loaded from YAML.

Every field has a default; `configs/run_default.yaml` spells them out and
`afmap run --print-config` prints the effective values.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import ClassVar, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from afmap_core.errors import DataError
from configs.mapping import TsdfConfig
from configs.poses import PoseSourceOptions
from configs.sources import SourceSelection

REPO = Path(__file__).resolve().parents[1]
SHIPPED_NAME = "afnet_cpu.pt"
#: Where a wheel (a non-editable install) puts the shipped checkpoint: pyproject's
#: [tool.setuptools.data-files] installs checkpoints/afnet_cpu.pt under the environment.
INSTALLED_CHECKPOINTS = Path("share") / "afmap" / "checkpoints"


def shipped_checkpoint(prefix: str | Path = sys.prefix) -> Path:
    """The shipped checkpoint: the checkout's checkpoints/ (a clone, an editable install),
    else the copy installed under `prefix`/share/afmap/checkpoints; the checkout's path when
    neither holds it (the not-found error then names it)."""
    for folder in (REPO / "checkpoints", Path(prefix) / INSTALLED_CHECKPOINTS):
        if (folder / SHIPPED_NAME).is_file():
            return folder / SHIPPED_NAME
    return REPO / "checkpoints" / SHIPPED_NAME


SHIPPED_CHECKPOINT = shipped_checkpoint()


def resolve_checkpoint(checkpoint: str | Path) -> Path:
    """The checkpoint file; a relative path missing here is tried in the checkout."""
    path = Path(checkpoint)
    if not path.is_absolute() and not path.is_file():
        if (REPO / path).is_file():  # a path relative to the checkout, as in the presets
            return REPO / path
    return path


class DepthStageConfig(BaseModel):
    """Which network makes the depth and how it is fed."""

    model_config = ConfigDict(extra="forbid")
    source: Literal["network", "ground-truth"] = Field(
        "network", description="'ground-truth' fuses the dense synthetic depth instead "
                               "(checks the fusion itself)")
    checkpoint: str = Field(str(SHIPPED_CHECKPOINT),
                            description="our checkpoint (afmap train) or the released one")
    checkpoint_format: Literal["auto", "afmap", "official"] = Field(
        "auto", description="'official' = the authors' model_kitti.pth (uses the rule fusion)")
    fusion: Literal["checkpoint", "af", "guided", "rule", "none"] = Field(
        "checkpoint", description="fusion of the branches; 'checkpoint' keeps the model's own")
    camera: int = Field(2, ge=0, le=3, description="camera fed to the network (0/1 grey are "
                                                   "replicated to three channels)")
    sources: SourceSelection | None = Field(
        None, description="which frames are a window's sources; null = the policy the "
                          "checkpoint was trained with (the shipped one: at least 0.7 m away)")
    pose_correction: bool = Field(True, description=(
        "AFNet-Pose checkpoints (model.pose_correction): false switches the pose correction "
        "module off, so the window's input poses go to the multi-view branch as they are "
        "(AFNet's column beside AFNet-Pose's in the SLAM-pose table); no effect otherwise"))
    device: Literal["auto", "cpu", "cuda"] = "auto"
    precision: Literal["fp32", "bf16", "fp16"] = Field("fp32", description=(
        "the network in fp32, or under torch.autocast in bf16 (CPU or CUDA) or fp16 (CUDA "
        "only: an error before any work elsewhere); afnet.precision states what it costs"))
    threads: int = Field(0, ge=0, description="torch threads; 0 = torch's default")


class EvalConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    protocol: Literal["afnet", "kitti"] = "afnet"
    ground_truth: Literal["auto", "dense", "lidar", "none"] = Field(
        "auto", description="auto: dense synthetic depth if present, else projected LiDAR")
    instance_masks: str | None = Field(
        None, description="folder in the sequence with instance masks (NNNNNN.png, non-zero = "
                          "may move) for the dynamic-region metrics of real data; synthetic "
                          "sequences use their true dynamic_<cam>/ masks")


class RecordConfig(BaseModel):
    """What the run's recording (run.rrd) holds, and how compactly (benchmarks/RESULTS_viewer.md)."""

    model_config = ConfigDict(extra="forbid")
    enabled: bool = True
    map_every: int = Field(20, ge=1, description="log the growing map every N frames (and "
                           "at the last); 10 was the default before the viewer benchmark")
    lidar_stride: int = Field(16, ge=1, description="log every N-th LiDAR point (about 8000 of "
                              "a 64-beam scan; 4 was the default before the viewer benchmark)")
    map_max_points: int = Field(50_000, ge=1000, description=(
        "the logged map is thinned (every k-th point) to at most this many points, so the "
        "recording's memory does not grow with the map; map.ply keeps every point (150000 "
        "before the viewer benchmark)"))
    jpeg_quality: int | None = Field(90, ge=1, le=100, description=(
        "the camera image as JPEG of this quality; null stores it losslessly (raw pixels)"))
    depth_encoding: Literal["png", "uint16", "float32"] = Field("png", description=(
        "the depth maps and the error map: 'png' 16-bit PNG, 'uint16' raw 16-bit (both "
        "metres x 256, 3.9 mm steps, as KITTI's depth PNGs), 'float32' the metres as computed"))

    def recording_options(self) -> dict:
        """The keyword arguments of `pipeline.mapping.recording.RunRecording` these settings give."""
        return {"jpeg_quality": self.jpeg_quality, "depth_encoding": self.depth_encoding}


class AdaptConfig(BaseModel):
    """Sequence adaptation (afnet/adaptation.py, `--adapt`): the network fine-tuned on the
    sequence's own images under the run's poses, self-supervised (photometric consistency
    with the window's sources and the stereo partner), before any depth is predicted."""

    model_config = ConfigDict(extra="forbid")
    enabled: bool = Field(False, description="adapt before predicting (--adapt)")
    steps: int = Field(150, ge=1, le=100000, description="optimiser steps at most")
    max_minutes: float | None = Field(10.0, gt=0, description="wall-clock bound of the steps")
    lr: float = Field(5e-5, gt=0, lt=1, description="AdamW learning rate (constant)")
    batch_size: int = Field(2, ge=1, le=64, description="windows a step")
    layers: Literal["all", "decoders", "branches"] = Field("decoders", description=(
        "what trains: all; decoders (all but the backbone); branches (the depth branches, "
        "upsampler and fusion, not the matching)"))
    single_weight: float = Field(1.0, ge=0, description="photometric term of d_single")
    multi_weight: float = Field(1.0, ge=0, description="photometric term of d_multi")
    fused_weight: float = Field(1.0, ge=0, description="photometric term of d_fuse")
    stereo: bool = Field(True, description="the stereo partner (cam 0<->1, 2<->3) as one more "
                                           "source, where the sequence has it")
    min_parallax_m: float | None = Field(None, ge=0, description=(
        "windows whose nearest temporal source is closer than this to the reference are left "
        "out (the stereo partner does not count: the per-pixel minimum over the sources lets "
        "a source that barely moved rebuild any depth) (null: the network's own sources.min_baseline, 0.7 m for the "
        "shipped one): where the camera barely moves the images do not fix the depth (the raw "
        "excerpt's frames 40-55, 0.7 m in all, lost 35 % adapted on alone); with no window "
        "left adaptation is skipped, and says so"))
    compare_frames: int = Field(4, ge=0, le=64, description=(
        "frames shown adapted against unadapted in the recording and report (and scored "
        "both ways where the sequence has depth ground truth)"))
    seed: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _weights(self) -> "AdaptConfig":
        if self.single_weight + self.multi_weight + self.fused_weight <= 0:
            raise ValueError("adapt: at least one of single_weight, multi_weight, fused_weight "
                             "must be > 0")
        return self


class RunConfig(BaseModel):
    CONFIG_NAME: ClassVar[str] = "run config"
    model_config = ConfigDict(extra="forbid")
    poses: str = Field("gt", description="gt | orb-stereo | orb-mono | kiss-icp | file:PATH")
    pose_options: PoseSourceOptions = Field(
        default_factory=PoseSourceOptions, description="options of each pose source by name "
        "(configs/poses.py); the run reads those of `poses`")
    depth: DepthStageConfig = Field(default_factory=DepthStageConfig)
    tsdf: TsdfConfig = Field(default_factory=TsdfConfig)
    evaluation: EvalConfig = Field(default_factory=EvalConfig)
    record: RecordConfig = Field(default_factory=RecordConfig)
    adapt: AdaptConfig = Field(default_factory=AdaptConfig)
    first_frame: int = Field(0, ge=0)
    last_frame: int | None = Field(None, ge=0, description="inclusive; None = the last frame")

    def frame_ids(self, n_frames: int, where: Path | str | None = None) -> list[int]:
        """The frames first_frame..last_frame of a sequence of `n_frames`; a DataError
        naming `where` (the sequence) when they do not lie inside it."""
        last = n_frames - 1 if self.last_frame is None else self.last_frame
        if not 0 <= self.first_frame <= last < n_frames:
            raise DataError(f"frames {self.first_frame}..{last} are not inside the sequence "
                            f"(0..{n_frames - 1})", where)
        return list(range(self.first_frame, last + 1))

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)
