"""Typed configuration of `afmap train` (one YAML file per training run)."""
from __future__ import annotations

from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from afmap_core.errors import ConfigError
from configs.model import LEGACY_SOURCE_KEY, ModelConfig, load_preset
from configs.poses import OPTION_MODELS, source_name
from configs.sources import SourceSelection
from configs.synth import WorldConfig


class SyntheticData(BaseModel):
    """Synthetic sequences from the generator, cached on disk by seed."""

    model_config = ConfigDict(extra="forbid")
    train_seeds: list[int] = Field(default_factory=lambda: list(range(1000, 1016)))
    val_seeds: list[int] = Field(default_factory=lambda: [9000, 9001])
    frames: int = Field(80, ge=3)
    cache_dir: str = "cache/synth"
    world: WorldConfig = Field(default_factory=WorldConfig, description=(
        "the generator's street and ego drive (e.g. stop: false for a car that keeps moving)"))
    extra_worlds: list[WorldConfig] = Field(default_factory=list, description=(
        "further worlds in which the train seeds are generated too (more sequences per seed); "
        "validation uses `world` only"))
    extra_world_seeds: list[int] | None = Field(None, description=(
        "the seeds generated in each of `extra_worlds` (default: all of train_seeds), e.g. a "
        "third of them so that the extra worlds take a quarter of the training sequences"))


class KittiData(BaseModel):
    """Real KITTI odometry sequences with LiDAR-projected ground truth."""

    model_config = ConfigDict(extra="forbid")
    root: str
    train_sequences: list[str] = Field(default_factory=list)
    val_sequences: list[str] = Field(default_factory=list)
    poses: str = "gt"


def check_pose_options(poses: str, options: dict) -> None:
    """ValueError unless `options` are options of the pose source `poses` (a typo or a bad
    value is an error when the config loads)."""
    if options:
        model = OPTION_MODELS.get(source_name(poses))
        if model is None:
            raise ValueError(f"pose source {poses!r} takes no pose_options "
                             f"(got {', '.join(options)})")
        model.model_validate(options)


class RealDriveData(BaseModel):
    """Frames of one real drive (a KITTI raw drive or odometry sequence folder) with
    LiDAR ground truth: `train_frames` are trained on; `val_frames` are held back and
    only scored (to choose between checkpoints, never trained on)."""

    model_config = ConfigDict(extra="forbid")
    path: str
    train_frames: tuple[int, int] = Field(description="[first, stop) frames trained on")
    val_frames: tuple[int, int] | None = Field(None, description="[first, stop) frames held back")
    poses: str = Field("kiss-icp", description="pose source of the windows (gt, kiss-icp, ...)")
    pose_options: dict = Field(default_factory=dict, description=(
        "options of that pose source (configs/poses.py), e.g. {ground: drop} for kiss-icp on "
        "front-half scans in slow traffic, whose default path is 24 % short on the raw excerpt "
        "in ../shared (benchmarks/RESULTS_poses.md)"))
    camera: int = Field(2, ge=0, le=3)
    repeat: int = Field(1, ge=1, description=(
        "each training window is drawn this many times per epoch (a few real frames "
        "beside thousands of synthetic ones)"))
    supervision: Literal["lidar", "photometric"] = Field("lidar", description=(
        "'lidar': the scans projected into the camera are the depth ground truth; "
        "'photometric': no depth ground truth is read (the drive may have no LiDAR): its "
        "windows train by rebuilding the reference image from its sources with the predicted "
        "depth and the poses (afnet.photometric, weight photometric_weight), so the poses "
        "must be metric (gt, kiss-icp); such a drive has no val_frames"))

    @model_validator(mode="after")
    def _pose_options(self) -> "RealDriveData":
        check_pose_options(self.poses, self.pose_options)
        return self

    @model_validator(mode="after")
    def _frames(self) -> "RealDriveData":
        if self.supervision == "photometric" and self.val_frames is not None:
            raise ValueError("a drive with supervision 'photometric' has no depth ground truth to "
                             "score val_frames on: leave val_frames out (frames outside "
                             "train_frames are never trained on)")
        for name in ("train_frames", "val_frames"):
            r = getattr(self, name)
            if r is not None and not 0 <= r[0] < r[1]:
                raise ValueError(f"{name} must be [first, stop) with 0 <= first < stop, got {list(r)}")
        t, v = self.train_frames, self.val_frames
        if v is not None and t[0] < v[1] and v[0] < t[1]:
            raise ValueError(f"train_frames {list(t)} and val_frames {list(v)} overlap")
        return self


class SplitData(BaseModel):
    """A KITTI split over KITTI's layouts (pipeline/training/split_data.py): every frame of
    `file` the reference of a training window with its drive neighbours as sources, its
    target the annotated depth (or the projected LiDAR); `val_file`'s frames scored at each
    validation, never trained on. Each line names its camera (data.camera does not apply)."""

    model_config = ConfigDict(extra="forbid")
    file: str = Field(description=(
        "the training split: the released 'date drive mode frame' lines (e.g. "
        "kitti_eigen_train.txt), Monodepth's, or image paths"))
    data_root: str = Field(description=(
        "the folder holding rawdata/<date>/<drive> and train/, val/ (KITTI's "
        "depth-annotated release)"))
    gt: Literal["annotated", "lidar"] = Field("annotated", description=(
        "the target: KITTI's annotated depth (the paper's) or the raw LiDAR projected"))
    poses: str = Field("gt", description=(
        "pose source of the windows: gt (the drives' OXTS, as the release), file:DIR "
        "(DIR/<drive>.txt, as afmap eval writes them), kiss-icp, ..."))
    pose_options: dict = Field(default_factory=dict, description=(
        "options of that pose source (configs/poses.py)"))
    val_file: str | None = Field(None, description=(
        "a split scored at each validation (e.g. kitti_eigen_val.txt), never trained on"))

    @model_validator(mode="after")
    def _pose_options(self) -> "SplitData":
        check_pose_options(self.poses, self.pose_options)
        return self


class DataConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    synthetic: SyntheticData | None = Field(default_factory=SyntheticData)
    kitti: KittiData | None = None
    real: list[RealDriveData] = Field(default_factory=list, description=(
        "real drives with LiDAR: part trained on, part held back"))
    split: SplitData | None = Field(None, description=(
        "a KITTI split (the released kitti_eigen_train.txt) over KITTI raw and the "
        "depth-annotated release"))
    camera: int = Field(2, ge=0, le=3)


class OptimConfig(BaseModel):
    """AdamW with the paper's one-cycle schedule."""

    model_config = ConfigDict(extra="forbid")
    max_lr: float = Field(1e-4, gt=0, lt=1)
    weight_decay: float = Field(1e-2, ge=0)
    batch_size: int = Field(4, ge=1)
    steps: int = Field(2000, ge=0, description=(
        "joint steps (with fusion_steps: steps of the branches); 0 only with init_from "
        "and fusion_steps, a run that trains just the fusion on a trained checkpoint"))
    pct_start: float = Field(0.1, gt=0, lt=1)
    anneal_strategy: Literal["cos", "linear"] = Field("cos", description=(
        "how the one-cycle rate rises and falls (schedule 'steps'); 'linear' is the released "
        "AFNet trainer's"))
    cycle_momentum: bool = Field(True, description=(
        "cycle AdamW's beta1 against the rate (torch's OneCycleLR default; schedule "
        "'steps'); the released AFNet trainer keeps it fixed"))
    grad_clip: float = Field(5.0, gt=0)
    fusion_steps: int = Field(0, ge=0, description=(
        "a second stage of this many steps after `steps`: only the fusion module trains "
        "(its own AdamW and one-cycle schedule to fusion_max_lr), the branches frozen at "
        "their final weights in eval mode. With it the first stage leaves the fusion out "
        "(d_fuse = d_multi, no fused loss term). 0 = one joint stage (the paper)"))
    fusion_max_lr: float = Field(2e-3, gt=0, lt=1)
    freeze_norm_statistics: bool = Field(False, description=(
        "BatchNorm layers keep their running statistics (eval mode) while the weights train: "
        "for a short fine-tune of a converged checkpoint, whose statistics a few hundred "
        "batches of another mix (e.g. grey_prob) would otherwise replace"))
    stage1_fused_term: Literal["none", "geometric_mean"] = Field("none", description=(
        "with fusion_steps: the fused L1 term of stage 1. 'none' leaves it out; "
        "'geometric_mean' puts sqrt(d_s d_m) in its place (what a jointly trained AF "
        "module converges to here), so the branches get the joint run's gradients"))

    max_minutes: float | None = Field(None, gt=0, description=(
        "wall-clock budget of the run's training loop, over all its processes (resumes "
        "add up): when it is spent the run stops cleanly after the step in hand, saves "
        "last.pt, says so and exits; a later run resumes (with a larger budget, or with "
        "schedule 'minutes' the same budget, which then finishes it)"))
    schedule: Literal["steps", "minutes"] = Field("steps", description=(
        "what the one-cycle learning rate follows: 'steps' (step / steps, torch's "
        "OneCycleLR) or 'minutes': the larger of step / steps and elapsed / max_minutes, "
        "so the schedule anneals to its end when the budget is spent, however fast the "
        "machine; the run is finished then (steps is the most it takes)"))

    @model_validator(mode="after")
    def _schedule(self) -> "OptimConfig":
        if self.schedule == "minutes":
            if self.max_minutes is None:
                raise ValueError("schedule 'minutes' follows the wall clock: give max_minutes")
            if self.fusion_steps:
                raise ValueError("schedule 'minutes' is for one joint stage: fusion_steps must be 0 "
                                 "(train the fusion in a run of its own)")
            if self.steps == 0:
                raise ValueError("schedule 'minutes' needs steps > 0 (the most it takes)")
            if self.anneal_strategy != "cos" or not self.cycle_momentum:
                raise ValueError("anneal_strategy and cycle_momentum shape schedule 'steps'; "
                                 "schedule 'minutes' keeps its own one-cycle rate")
        return self

    @property
    def total_steps(self) -> int:
        return self.steps + self.fusion_steps


class ColourReference(BaseModel):
    """Real frames whose colour statistics (per-channel mean and deviation, nothing
    else of them) the appearance randomisation moves synthetic samples towards."""

    model_config = ConfigDict(extra="forbid")
    path: str = Field(description="a KITTI raw drive or odometry sequence folder")
    camera: int = Field(2, ge=0, le=3)
    frames: tuple[int, int] = Field(description="[first, stop) frames read")

    @model_validator(mode="after")
    def _frames(self) -> "ColourReference":
        if not 0 <= self.frames[0] < self.frames[1]:
            raise ValueError(f"frames must be [first, stop) with 0 <= first < stop, got {list(self.frames)}")
        return self


class AppearanceConfig(BaseModel):
    """Appearance randomisation of the samples with dense (synthetic) depth
    (pipeline/training/appearance.py): colour statistics, exposure, sky, blur,
    vignetting, sensor noise, the same in every view of a sample. prob 0 = off."""

    model_config = ConfigDict(extra="forbid")
    prob: float = Field(0.0, ge=0, le=1, description="per synthetic sample, the chance of a new look")
    colour_reference: list[ColourReference] = Field(default_factory=list, description=(
        "real frames whose colour statistics are the targets (none: a random colour cast)"))
    exposure_ev: float = Field(0.7, ge=0, le=3, description="gain of +- this many stops")
    sky_prob: float = Field(0.6, ge=0, le=1, description="the sky replaced by a random gradient")
    blur_sigma: float = Field(0.8, ge=0, le=5, description="largest Gaussian blur, px")
    vignetting: float = Field(0.3, ge=0, le=0.9, description="largest fall-off at the corners")
    noise_std: float = Field(0.03, ge=0, le=0.2, description="largest read and shot noise (of 1)")


class AugmentConfig(BaseModel):
    """Pose noise (so the AF module learns when to distrust the multi-view branch)
    and photometric changes."""

    model_config = ConfigDict(extra="forbid")
    pose_noise_prob: float = Field(0.5, ge=0, le=1)
    pose_noise_max_delta: float = Field(0.05, ge=0, le=0.5)
    identity_prob: float = Field(0.1, ge=0, le=1)
    pose_noise_from_step: int = Field(0, ge=0, description=(
        "training steps with the true poses only, before pose noise and ID samples begin "
        "(so the multi-view branch first learns to match)"))
    photometric: float = Field(1.0, ge=0, le=3)
    grey_prob: float = Field(0.0, ge=0, le=1, description=(
        "per sample, every view turned grey (the luma of a grey camera, replicated to three "
        "channels), so that the network also reads KITTI's grey cameras 0/1"))
    flip_prob: float = Field(0.0, ge=0, le=1, description=(
        "per sample, mirror every view left-right (images, depth, cx and the poses "
        "mirrored alike, so the geometry stays consistent)"))
    appearance: AppearanceConfig = Field(default_factory=AppearanceConfig)
    world_scale_prob: float = Field(0.0, ge=0, le=1, description=(
        "per sample left with its true poses, the chance that its world is scaled by s: every "
        "camera's translation and the ground-truth depth times s, the images unchanged. Such a "
        "world agrees with its poses and only the poses tell its scale, so the multi-view "
        "branch learns to follow them; the single-view, fused and confidence terms leave "
        "these samples out (the images cannot tell s)"))
    world_scale_max: float = Field(0.2, ge=0, le=1, description=(
        "s = exp(U(-ln(1 + m), ln(1 + m))) for this m"))
    multi_loss: Literal["all", "true_poses"] = Field("all", description=(
        "which samples the multi-view L1 term sees: 'true_poses' leaves out the samples "
        "whose poses were perturbed (pose noise, ID), so the branch is not taught to "
        "ignore the poses; the fused and confidence terms still see them"))


class MatchingStageConfig(BaseModel):
    """The matching stage (`stage: matching`, pipeline/training/matching_stage.py; issue 17,
    the shipped recipe's stage 1, configs/train_matching.yaml): only what builds the cost
    volume trains (the backbone, the matching features and the cost volume's 3D reduction),
    scored on the volume itself, no decoder: L1 of the soft-argmax log-depth over the planes
    against the ground truth's log-depth at each cell's centre pixel, plus ce_weight x the
    cross-entropy on the plane nearest it, over the cells inside the model's depth range.
    Batches are drawn with replacement by a generator seeded by the step (and `seed` when
    it is not 0); at its end the volume's depth is scored on held-out synthetic worlds."""

    model_config = ConfigDict(extra="forbid")
    ce_weight: float = Field(0.1, ge=0, description="weight of the nearest-plane cross-entropy")
    exposure: float = Field(0.2, ge=0, lt=1, description=(
        "per sample, every view's brightness times U(1 - e, 1 + e) before normalisation "
        "(the stage's only augmentation; optim's and augment's do not apply)"))
    data_size: tuple[int, int] | None = Field(None, description=(
        "[W, H] the training frames are generated and loaded at (default: the model's)"))
    crop: tuple[int, int] | None = Field(None, description=(
        "[W, H] one random window per sample (the same in its views, the principal point "
        "moved) cut from the frames at each step, e.g. 320x96 steps at 640x192's parallax; "
        "default: whole frames"))
    eval_seeds: list[int] = Field(default_factory=lambda: [4000, 4001], description=(
        "held-out synthetic worlds scored at the stage's validations (synth:SEED:FRAMES:WxH, "
        "cached in data.synthetic.cache_dir): soft-argmax and argmax depth from the volume at "
        "true poses, pose noise 0.05 and ID, per depth band (eval.json)"))
    eval_frames: int = Field(40, ge=1, description="frames of each held-out world")
    eval_every: int = Field(2, ge=1, description="every n-th frame of them is scored")
    eval_size: tuple[int, int] | None = Field(None, description=(
        "[W, H] of the held-out frames scored (default: the model's)"))


#: What the matching stage does not read: set to other than its default with `stage:
#: matching`, an error (the stage always keeps to the model's depth range).
MATCHING_IGNORES = ("augment", "photometric_weight", "volume_loss_weight", "pose_loss_weight",
                    "loss_in_model_depth_range")


class TrainConfig(BaseModel):
    CONFIG_NAME: ClassVar[str] = "training config"
    model_config = ConfigDict(extra="forbid")
    model: ModelConfig | str = "small"
    model_overrides: dict[str, Any] = Field(default_factory=dict, description=(
        "model config keys set over `model` (e.g. max_depth: 80.0)"))
    sources: SourceSelection = Field(default_factory=SourceSelection, description=(
        "which frames are the sources of a training window; the checkpoint stores it, "
        "and a run uses it unless told otherwise (depth.sources)"))
    stage: Literal["depth", "matching"] = Field("depth", description=(
        "what the run trains: 'depth', the network's depth (one joint stage, or the branches "
        "then the fusion with optim.fusion_steps); 'matching', only what builds the cost "
        "volume, with a loss on the volume itself (`matching`; the shipped recipe's stage 1, "
        "configs/train_matching.yaml), in one process"))
    matching: MatchingStageConfig = Field(default_factory=MatchingStageConfig, description=(
        "the matching stage's loss, augmentation, data size and held-out scoring (stage "
        "'matching' only)"))
    data: DataConfig = Field(default_factory=DataConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)
    augment: AugmentConfig = Field(default_factory=AugmentConfig)
    loss_in_model_depth_range: bool = Field(True, description=(
        "leave ground truth outside the model's depth range (its min_depth..max_depth) "
        "out of the loss (the anchors cannot reach it; see afnet.loss)"))
    photometric_weight: float = Field(0.0, ge=0, description=(
        "weight of the self-supervised photometric term (afnet.photometric) on the windows of "
        "real drives with supervision 'photometric', for each branch's depth (single, multi, "
        "fused), on the samples whose poses were left unperturbed"))
    volume_loss_weight: float = Field(0.0, ge=0, description=(
        "weight of the loss on the cost volume itself (afnet.loss.cost_volume_loss: "
        "soft-argmax log-depth L1 + plane cross-entropy, on the samples the multi-view "
        "term sees); 0 = the paper's loss"))
    pose_loss_weight: float = Field(0.0, ge=0, description=(
        "weight of AFNet-Pose's pose term (afnet.pose_correction.pose_loss: L1 of the predicted "
        "Euler angles and translation against the true relative poses, on every sample); "
        "with model pose_correction true"))
    precision: Literal["fp32", "bf16", "fp16"] = Field("fp32", description=(
        "the forward pass and loss in fp32, or under torch.autocast in bf16 (CPU or CUDA) or "
        "fp16 (CUDA only, with a gradient scaler; an error before any work elsewhere); the "
        "weights and the optimiser stay fp32"))
    channels_last: bool = Field(True, description=(
        "2D convolution weights in channels_last memory format (oneDNN's fast path: "
        "16 % less time per step on this CPU, benchmarks/RESULTS_training.md)"))
    init_from: str | None = Field(None, description=(
        "an afmap checkpoint whose weights this run starts from; every tensor but the "
        "fusion module's must fit the model config, the fusion module's are taken only "
        "when its fusion is the same kind. With optim.steps 0 and fusion_steps N the run "
        "fits a new fusion to that checkpoint's frozen branches"))
    seed: int = 0
    threads: int = Field(0, ge=0, description="torch threads per process; 0 = leave as is")
    val_every: int = Field(250, ge=1, description="steps between validations ('epochs')")
    checkpoint_every: int = Field(100, ge=1)
    out_dir: str = "runs/train"
    device: Literal["auto", "cpu", "cuda"] = "auto"

    @model_validator(mode="before")
    @classmethod
    def _legacy_keys(cls, data):
        """Keys as configs had them before: loss_in_depth_range, and
        model_overrides.source_min_baseline (before `sources`)."""
        if isinstance(data, dict) and "loss_in_depth_range" in data:
            if "loss_in_model_depth_range" in data:
                raise ValueError("loss_in_depth_range is the old name of "
                                 "loss_in_model_depth_range; give loss_in_model_depth_range only")
            data = {k: v for k, v in data.items() if k != "loss_in_depth_range"} | {
                "loss_in_model_depth_range": data["loss_in_depth_range"]}
        if isinstance(data, dict) and isinstance(data.get("model_overrides"), dict) \
                and LEGACY_SOURCE_KEY in data["model_overrides"]:
            overrides = dict(data["model_overrides"])
            baseline = overrides.pop(LEGACY_SOURCE_KEY)
            if "sources" in data:
                raise ValueError(f"model_overrides.{LEGACY_SOURCE_KEY} and sources both given; "
                                 "keep sources.min_baseline only")
            data = {**data, "model_overrides": overrides, "sources": {"min_baseline": baseline}}
        return data

    @model_validator(mode="after")
    def _data(self) -> "TrainConfig":
        if self.optim.steps == 0 and not (self.init_from and self.optim.fusion_steps):
            raise ValueError("optim.steps 0 trains nothing but a fusion stage: it needs "
                             "init_from (the trained branches) and optim.fusion_steps > 0")
        if self.data.synthetic is None and self.data.kitti is None and not self.data.real \
                and self.data.split is None:
            raise ValueError("data needs 'synthetic', 'kitti', 'real' or 'split'")
        photometric = [d.path for d in self.data.real if d.supervision == "photometric"]
        if photometric and self.photometric_weight <= 0:
            raise ValueError(f"data.real {photometric} train by the photometric term only, but "
                             "photometric_weight is 0: give it a weight (e.g. 1.0)")
        if self.pose_loss_weight > 0 and not self.model_config_resolved().pose_correction:
            raise ValueError("pose_loss_weight trains AFNet-Pose's pose decoder: set model "
                             "pose_correction: true (model_overrides) or leave the weight 0")
        if self.stage == "matching":
            fields = type(self).model_fields
            ignored = [k for k in MATCHING_IGNORES
                       if getattr(self, k) != fields[k].get_default(call_default_factory=True)]
            if ignored:
                raise ValueError(f"stage 'matching' trains the cost volume with a loss of its own "
                                 f"(matching.*): it does not read {ignored}; leave them out")
            if self.optim.fusion_steps or self.optim.steps == 0:
                raise ValueError("stage 'matching' is one stage of optim.steps > 0: fusion_steps "
                                 "must be 0")
        elif self.matching != MatchingStageConfig():
            raise ValueError("`matching` configures stage 'matching': give stage: matching, or "
                             "leave it out")
        if self.model_overrides:
            unknown = sorted(set(self.model_overrides) - set(ModelConfig.model_fields))
            if unknown:
                raise ValueError(f"model_overrides: unknown model config keys {unknown}")
            try:
                self.model_config_resolved()
            except ConfigError as exc:
                raise ValueError(f"model_overrides: {exc}") from None
        return self

    def data_size(self) -> tuple[int, int]:
        """(W, H) the training frames are generated and loaded at: the model's, or
        matching.data_size for stage 'matching' when given."""
        if self.stage == "matching" and self.matching.data_size is not None:
            return tuple(self.matching.data_size)
        m = self.model_config_resolved()
        return (m.width, m.height)

    def model_config_resolved(self) -> ModelConfig:
        base = load_preset(self.model) if isinstance(self.model, str) else self.model
        if not self.model_overrides:
            return base
        return ModelConfig.from_dict({**base.model_dump(mode="json"), **self.model_overrides},
                                     source="training config (model with model_overrides)")

