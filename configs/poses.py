"""Typed options of the pose sources (slam_adapters), with the defaults in code.

Each source has one model; unknown keys are errors (extra="forbid") so a typo in
a YAML file or a keyword argument never passes silently. Pixel thresholds are
for full KITTI resolution (about 1241 x 376).
"""
from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from afmap_core.errors import ConfigError
from configs.loading import DuplicateKeyError, safe_load, set_dotted


class _Options(BaseModel):
    CONFIG_NAME: ClassVar[str] = "pose source options"
    model_config = ConfigDict(extra="forbid", frozen=True)


class OrbFeatureConfig(_Options):
    """ORB detection: how many features, on which pyramid, spread over which grid."""

    n_features: int = Field(1500, ge=50, description="features kept per image")
    scale_factor: float = Field(1.2, gt=1.0, le=2.0, description="pyramid scale step")
    n_levels: int = Field(4, ge=1, le=12, description="pyramid levels")
    fast_threshold: int = Field(12, ge=1, le=100, description="FAST corner threshold")
    edge_threshold: int = Field(19, ge=7, le=63, description="border and patch size (px)")
    grid_cell_px: int = Field(40, ge=8, description="cell size of the spreading grid (px)")


class TrackingConfig(_Options):
    """Frame-to-keyframe tracking shared by the stereo and monocular sources."""

    relocalise_radius_px: float = Field(120.0, gt=0, description="ORB search window around "
                                        "each landmark's predicted projection when following "
                                        "it with Lucas-Kanade failed")
    max_hamming: int = Field(64, ge=1, le=256, description="largest descriptor distance of a match")
    ratio: float = Field(0.9, gt=0, le=1.0, description="best / second-best distance ratio test")
    klt_window_px: int = Field(11, ge=5, description="Lucas-Kanade window (px)")
    pnp_reprojection_px: float = Field(1.5, gt=0, description="RANSAC inlier threshold (px)")
    pnp_iterations: int = Field(200, ge=10)
    min_inliers: int = Field(30, ge=6, description="fewer PnP inliers than this is a tracking loss")
    max_step_m: float = Field(5.0, gt=0, description="stereo: a frame-to-frame step longer than "
                              "this is a tracking loss (50 m/s at 10 Hz); monocular maps have no "
                              "metres and use 5 x the recent median step instead")
    stationary_px: float = Field(0.35, ge=0, description="median image motion below which the "
                                 "camera is taken as standing still and the pose is held")
    keyframe_min_inliers: int = Field(150, ge=10, description="fewer tracked landmarks than this "
                                      "makes the frame a keyframe")
    keyframe_inlier_ratio: float = Field(0.5, gt=0, le=1.0, description="tracked share of the "
                                         "keyframe's landmarks below which a new keyframe is made")
    max_lost_predict: int = Field(5, ge=0, description="lost frames predicted with the constant "
                                  "velocity model before the pose is held")


class StereoOrbConfig(_Options):
    """`orb-stereo` (the paper's ORB2): metric stereo visual odometry on cams 0 and 1."""

    seed: int = Field(0, ge=0, description="seed of OpenCV's RANSAC sampling (same seed, same "
                      "trajectory)")
    cameras: tuple[int, int] = Field((0, 1), description="(left, right) cameras of the stereo "
                                     "pair: (0, 1) grey, (2, 3) colour (converted to grey)")
    features: OrbFeatureConfig = OrbFeatureConfig()
    tracking: TrackingConfig = TrackingConfig()
    row_tolerance_px: float = Field(1.5, gt=0, description="stereo match: largest row difference")
    stereo_max_hamming: int = Field(80, ge=1, le=256, description="stereo match: largest "
                                    "descriptor distance (the SAD refinement checks it again)")
    stereo_ratio: float = Field(0.95, gt=0, le=1.0, description="stereo match: ratio test")
    min_depth_m: float = Field(1.0, gt=0)
    max_depth_m: float = Field(60.0, gt=0, description="farther stereo points are not landmarks, "
                               "unless the keyframe has fewer than min_keyframe_points within "
                               "near_depth_m")
    min_keyframe_points: int = Field(200, ge=0, description="a keyframe with fewer stereo points "
                                     "within near_depth_m (a highway's) keeps every point up to "
                                     "far_depth_m")
    near_depth_m: float = Field(30.0, gt=0, description="see min_keyframe_points")
    far_depth_m: float = Field(1000.0, gt=0, description="no stereo point is a landmark beyond "
                               "this (disparity 0.4 px at KITTI's rig)")
    keyframe_max_translation_m: float = Field(6.0, gt=0, description="travel since the keyframe "
                                              "that forces a new keyframe")
    keyframe_max_rotation_deg: float = Field(10.0, gt=0)


class DenseFlowConfig(_Options):
    """The dense points of `depth_scale.points: dense` (slam_adapters/dense_flow.py): DIS
    optical flow from a keyframe to the frame before it, triangulated with the tracked
    motion between them."""

    scale: float = Field(0.5, gt=0, le=1, description="image scale the flow runs at")
    step_px: int = Field(2, ge=1, description="grid step of the points, in pixels of the scaled image")
    max_fb_px: float = Field(1.0, gt=0, description="forward-backward flow disagreement "
                             "above which a point is dropped (scaled pixels)")
    max_epipolar_px: float = Field(0.5, gt=0, description="distance of the flow's end from "
                                   "the motion's epipolar line above which a point is dropped "
                                   "(scaled pixels; moving objects, wrong flow)")
    min_angle_deg: float = Field(1.0, gt=0, description="points seen under a smaller ray "
                                 "angle from the two cameras are dropped (the focus of "
                                 "expansion, the far range)")
    min_fraction: float = Field(0.05, ge=0, lt=1, description="a keyframe where fewer of "
                                "the grid's pixels are kept gives no dense points (its "
                                "landmarks are used): slow driving, where what is left is "
                                "mostly other cars")


class DepthScaleConfig(_Options):
    """orb-mono's scale from the network's single-view depth (`scale_policy: depth`).

    At each keyframe (the initialisation's second frame included) AFNet's single-view
    branch runs on the tracked camera's image alone (no poses), and the keyframe's scale
    (metres per map unit) is a robust median of the ratios of that depth to the
    triangulated depth of points the keyframe sees. With `points: dense` (the default)
    those are the pixels that optical flow to the previous frame follows and the tracked
    motion explains (`dense`, slam_adapters/dense_flow.py): much of the image, the road
    included, rather than the corners, which sit on depth edges where the network's
    quarter-size depth map takes in the background (KITTI 06: +35.8 % with the landmarks,
    +4.0 % dense; benchmarks/RESULTS_poses.md). A keyframe without enough dense points
    (slow driving) and `points: landmarks` use the landmarks the keyframe observes. Then:

    1. landmarks where the network is at its far limit (`far_limit` of the model's
       max_depth: sky, the horizon) or outside min_depth_m..max_depth_m are dropped;
    2. optionally (`iterations` > 0) the landmarks are then selected by their *map* depth
       times the current estimate, within min_depth_m..max_depth_m, and the estimate
       redone until it settles. Off by default: it removes the far points a network places
       too near (synthetic highways: -33..-46 % -> -3..-9 %), but where the network
       compresses depth (near points too far, as on the grey KITTI 06 images) it runs away
       (06: +115 %);
    3. landmarks (not dense points) on an image edge rather than a corner are dropped (`min_corner_ratio`: the
       smaller over the larger eigenvalue of the image's structure tensor at the landmark).
       Along a lane line or a kerb, which runs towards the focus of expansion, the tracker
       cannot see the motion along the edge, so the triangulated depth there is far too large
       (synthetic highway seed 901: 94 % of the landmarks nearer than 40 m, at 2.5 times
       their true depth) while the network's depth there is right;
    4. of those, the half the network is most confident about (`confidence_quantile`);
    5. each median drops log-ratios more than `outlier_mad` scaled median absolute
       deviations (at least 5 %) from the median (moving cars, wrong matches).

    The scale applied to a frame is the median of `window` keyframe scales of its map
    (a re-initialisation after a loss starts a new one): those nearest to the frame
    (`smoothing: centred`) or the last ones (`running`).
    """

    checkpoint: str = Field("checkpoints/afnet_cpu.pt", description="the AFNet checkpoint "
                            "(afmap's or the released model_kitti.pth); relative paths are "
                            "tried in the checkout too")
    min_depth_m: float = Field(3.0, gt=0, description="landmarks nearer (by the network's "
                               "depth; with iterations, by the scaled map depth) are not used")
    max_depth_m: float = Field(80.0, gt=0, description="landmarks farther (by the network's "
                               "depth; with iterations, by the scaled map depth) are not used")
    far_limit: float = Field(0.95, gt=0, le=1, description="network depth at or above this "
                             "fraction of the model's max_depth is the sky or the horizon")
    iterations: int = Field(0, ge=0, description="most rounds of selection by the scaled map "
                            "depth (they stop when the scale moves by less than 0.1 %); 0: none")
    confidence_quantile: float = Field(0.5, ge=0, lt=1, description="landmarks whose "
                                       "single-view confidence is below this quantile of the "
                                       "selected ones are dropped (0: keep all)")
    outlier_mad: float = Field(3.0, gt=0, description="log-ratio outlier cut, in (scaled) "
                               "median absolute deviations")
    min_corner_ratio: float = Field(0.1, ge=0, lt=1, description="landmarks whose structure "
                                    "tensor (7x7 window) has a smaller-to-larger eigenvalue "
                                    "ratio below this lie on an edge, not a corner, and are "
                                    "dropped (0: keep all)")
    min_points: int = Field(30, ge=5, description="a keyframe with fewer usable landmarks "
                            "gives no scale estimate")
    window: int = Field(10, ge=1, description="keyframe scales in a frame's median")
    smoothing: Literal["centred", "running"] = Field("centred", description=(
        "which of its map's keyframe scales a frame takes: the `window` nearest to it, "
        "before and after (`centred`, offline: frames come out once later keyframes can no "
        "longer change the choice), or the last `window` so far (`running`)"))
    points: Literal["landmarks", "dense"] = Field("dense", description=(
        "which points' map depth the network's is compared with: dense points triangulated "
        "from optical flow to the previous frame (`dense`; a keyframe without enough of them "
        "uses its landmarks), or the keyframe's landmarks alone"))
    dense: DenseFlowConfig = DenseFlowConfig()
    threads: int = Field(0, ge=0, description="torch CPU threads for the network (0: leave "
                         "torch's setting; on a loaded machine 1 can be several times faster)")


class MonoOrbConfig(_Options):
    """`orb-mono` (the paper's ORB1): monocular visual odometry on one camera (cam 0 by
    default, else the first camera the sequence has: a KITTI raw drive may have cam 2 only).

    scale_policy: 'depth' scales the map by the network's single-view depth at each
    keyframe against the map's depth of the pixels optical flow follows, or of the
    landmarks (`depth_scale`; no ground truth needed, the AFNet checkpoint does it); 'ground-height' scales the map so that the camera stands
    `camera_height_m` above the road, measured on the road patch ahead between
    keyframes (no ground truth needed); 'sim3-to-gt' aligns the whole trajectory to the
    ground truth with Sim(3) (evaluation only: it needs ground truth and the full
    sequence before it can emit a pose); 'none' keeps the map's own unit (the
    first baseline).
    """

    seed: int = Field(0, ge=0, description="seed of OpenCV's RANSAC sampling (same seed, same "
                      "trajectory)")
    camera: int | None = Field(None, ge=0, le=3, description="the camera, any the sequence has "
                               "(0/1 grey, 2/3 colour converted to grey); None: cam 0 if the "
                               "sequence has it, else its first camera. Poses still come out as "
                               "T_w_cam0")
    features: OrbFeatureConfig = OrbFeatureConfig(n_features=1500)
    tracking: TrackingConfig = TrackingConfig()
    scale_policy: Literal["depth", "ground-height", "sim3-to-gt", "none"] = "ground-height"
    depth_scale: DepthScaleConfig = DepthScaleConfig()
    camera_height_m: float = Field(1.65, gt=0, description="KITTI's cam0 height above the road")
    init_min_parallax_px: float = Field(12.0, gt=0, description="median image motion needed "
                                        "before the two-view initialisation")
    init_min_points: int = Field(100, ge=20, description="triangulated points needed to initialise")
    essential_threshold_px: float = Field(1.0, gt=0, description="RANSAC threshold of the "
                                          "essential matrix")
    min_triangulation_deg: float = Field(1.0, gt=0, description="smallest ray angle of a new "
                                         "landmark")
    keyframe_parallax_px: float = Field(40.0, gt=0, description="median image motion since the "
                                        "keyframe that makes a new keyframe")
    ground_roi: tuple[float, float, float, float] = Field(
        (0.3, 0.72, 0.4, 0.23), description="road patch ahead (left, top, width, height) as "
        "fractions of the image, where the camera height is measured")
    ground_min_score: float = Field(0.5, gt=0, lt=1, description="correlation the aligned road "
                                    "patch needs for a height measurement to count")
    ground_max_baseline: float = Field(3.0, gt=0, description="the road height is measured "
                                       "between the keyframe and the current frame unless their "
                                       "distance exceeds this many camera heights (fast driving), "
                                       "then between the previous frame and the current one")
    ground_window: int = Field(7, ge=1, description="keyframe scales in a frame's median "
                               "(ground-height)")
    ground_smoothing: Literal["centred", "running"] = Field("centred", description=(
        "which of its map's keyframe heights a frame's ground-height scale takes: the "
        "`ground_window` nearest to it, before and after (`centred`), or the last ones "
        "(`running`); as depth_scale.smoothing"))
    bundle_adjustment: bool = Field(True, description="windowed bundle adjustment at each "
                                    "keyframe (holds the scale and rotation drift down)")
    ba_window: int = Field(5, ge=3, description="keyframes in the bundle adjustment window")
    ba_iterations: int = Field(4, ge=1)
    ba_max_points: int = Field(600, ge=20, description="landmarks in the adjustment, the most "
                               "often seen first")
    ba_outlier_px: float = Field(3.0, gt=0, description="observations off by more after the "
                                 "adjustment are dropped")


class KissIcpSourceConfig(_Options):
    """`kiss-icp`: LiDAR odometry on the velodyne scans (the kiss-icp library's own options)."""

    max_range_m: float = Field(100.0, gt=0)
    min_range_m: float = Field(0.0, ge=0)
    voxel_size_m: float | None = Field(None, gt=0, description="default: max_range / 100")
    deskew: bool = Field(False, description="motion-compensate each scan (needs scans taken "
                         "over a sweep; the synthetic scans are instantaneous)")
    kitti_scan_correction: bool = Field(False, description="kiss-icp's vertical-angle correction "
                                        "of the real KITTI HDL-64 scans")
    max_threads: int = Field(0, ge=0, description="0: the process's budget "
                             "(OMP_NUM_THREADS when set, else the cores it may use)")
    min_points: int = Field(100, ge=1, description="a scan with fewer points is a tracking loss")
    ground: Literal["keep", "drop", "split"] = Field("split", description=(
        "the road's returns (within ground_margin_m of a RANSAC plane under each scan, "
        "slam_adapters/lidar_ground.py). 'split' (default): each scan is registered with "
        "them and without, height, pitch and roll taken from the first, heading and "
        "horizontal motion from the second (slam_adapters/split_odometry.py); 'keep': "
        "registered as they are (kiss-icp's own way): they hold height, pitch and roll, but "
        "their rings move with the car and pull the motion short where the road is most of "
        "the scan (front-half scans, slow traffic: the raw excerpt in ../shared, 6.1 m against "
        "8.0 m by camera + LiDAR); 'drop': left out, the path right (7.9 m) at the price of "
        "pitch and roll (benchmarks/RESULTS_poses.md)"))
    ground_margin_m: float = Field(0.3, gt=0, description="returns less than this above the "
                                   "ground plane (or below it) are the road")


class FileSourceOptions(_Options):
    """`file:PATH` options other than the path (which the spec gives)."""

    metric: bool | None = Field(None, description="False for monocular trajectories (scored "
                                "with Sim(3)); default: the file's own '# metric: true|false' "
                                "header line, else its status file's header, else True")
    orthonormalize: bool = Field(False, description="a KITTI pose whose rotation is not a "
                                 "rotation (|R^T R - I| or |det R - 1| above 1e-3) is projected "
                                 "onto the nearest rotation with a warning instead of refused "
                                 "(a reflection, det < 0, is refused either way)")
    max_time_offset_s: float | None = Field(None, gt=0, description="largest gap between a TUM "
                                            "timestamp and its frame's time; default half the "
                                            "median frame interval")


class FileSourceConfig(FileSourceOptions):
    """`file:PATH`: a trajectory written by another system (KITTI or TUM format)."""

    path: Path


class PoseSourceOptions(BaseModel):
    """The options of every pose source, by source name: `pose_options:` of a run config.

    A run reads the options of the source it uses (`options_for`); the others keep
    their defaults, so one config serves `afmap table`'s several sources. In YAML::

        pose_options:
          kiss-icp: {deskew: true}
          orb-mono: {camera: 2, scale_policy: none}
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_by_name=True,
                              validate_by_alias=True, serialize_by_alias=True)

    orb_stereo: StereoOrbConfig = Field(default_factory=StereoOrbConfig, alias="orb-stereo")
    orb_mono: MonoOrbConfig = Field(default_factory=MonoOrbConfig, alias="orb-mono")
    kiss_icp: KissIcpSourceConfig = Field(default_factory=KissIcpSourceConfig, alias="kiss-icp")
    file: FileSourceOptions = Field(default_factory=FileSourceOptions)

    def options_for(self, spec: str) -> dict:
        """Keyword options of `get_pose_source(spec, ...)` ({} for sources without any)."""
        name = source_name(spec)
        if name not in OPTION_MODELS:
            return {}
        return getattr(self, name.replace("-", "_")).model_dump()


#: Source name -> the model of its options (sources not listed take none).
OPTION_MODELS: dict[str, type[BaseModel]] = {
    "orb-stereo": StereoOrbConfig, "orb-mono": MonoOrbConfig,
    "kiss-icp": KissIcpSourceConfig, "file": FileSourceOptions}


def source_name(spec: str) -> str:
    """'file:runs/x.txt' -> 'file'; other specs are their own name."""
    return spec.partition(":")[0]


def _problems(exc: ValidationError) -> str:
    return "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'options'}: {e['msg']}"
                     for e in exc.errors())


def pose_option_overrides(sources: list[str], items: list[tuple[str, object, str]]) -> dict:
    """Dotted `pose_options.*` overrides of a run config from `poses.*` settings.

    sources: the pose-source specs the command runs. items: (key, value, origin),
    key without its `poses.` prefix: `SOURCE.KEY` sets that source's option,
    a bare `KEY` (or `KEY.SUBKEY`) sets it on every one of `sources` that has such
    an option. origin (`--set poses.deskew=true`, or a file) is what an error names.
    Each value is checked against the source's model as it is applied, so a wrong
    key or value fails here, in one line naming its origin.
    """
    names = [n for n in dict.fromkeys(source_name(s) for s in sources)]
    current: dict[str, dict] = {}
    out: dict = {}
    for key, value, origin in items:
        head, _, rest = key.partition(".")
        if head in OPTION_MODELS and rest:
            targets, key = [head], rest
        elif head in ("gt",) and rest:
            raise ConfigError(f"{origin}: pose source 'gt' takes no options")
        else:
            targets = [n for n in names if n in OPTION_MODELS
                       and head in OPTION_MODELS[n].model_fields]
            if not targets:
                have = "; ".join(f"{n}: {', '.join(OPTION_MODELS[n].model_fields)}"
                                 for n in names if n in OPTION_MODELS) or "none (gt has none)"
                raise ConfigError(f"{origin}: {head!r} is not an option of the pose source(s) "
                                  f"{', '.join(sources)}; expected one of {have}")
        for name in targets:
            opts = current.setdefault(name, {})
            set_dotted(opts, key, value, f"{origin}: option {key!r} of pose source {name!r}")
            model = OPTION_MODELS[name]
            try:
                model.model_validate(opts)
            except ValidationError as exc:
                raise ConfigError(f"{origin}: options of pose source {name!r}: "
                                  f"{_problems(exc)}") from None
            out[f"pose_options.{name}.{key}"] = value
    return out


def pose_config_items(path: str | Path, sources: list[str]) -> list[tuple[str, object, str]]:
    """The settings of a `--poses-config` YAML file as (key, value, origin) items.

    The file holds either one source's options (`deskew: true`; they go to every
    source of the command that has them) or options by source name
    (`kiss-icp: {deskew: true}`). An argument that is no file but a YAML mapping is
    taken as the file's text (`--poses-config 'deskew: true'`).
    """
    inline = _inline_mapping(path)
    if inline is not None:
        return _items(inline, {}, f"--poses-config {path!r}")
    path = Path(path)
    try:
        text = path.read_text()
        data = safe_load(text)
    except FileNotFoundError:
        raise ConfigError(f"{path}: pose options file not found, nor an inline YAML mapping "
                          "such as 'deskew: true'") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder; expected a pose options YAML file or an "
                          "inline YAML mapping such as 'deskew: true'") from None
    except DuplicateKeyError as exc:
        raise ConfigError(f"{path}:{exc.line}: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        raise ConfigError(f"{where}: not valid YAML; expected a mapping of pose-source "
                          "options, e.g. 'kiss-icp: {deskew: true}'") from None
    if data is None:
        return []
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of pose-source options, got "
                          f"{type(data).__name__}")
    return _items(data, {k: f"{path}:{i}" for i, k in _top_level_lines(path)}, f"{path}:1")


def _inline_mapping(arg: str | Path) -> dict | None:
    """The YAML mapping `arg` spells when it is no existing path ('deskew: true'), else None."""
    if isinstance(arg, Path) or Path(arg).exists():
        return None
    try:
        data = safe_load(arg)
    except DuplicateKeyError as exc:
        raise ConfigError(f"--poses-config {arg!r}: {exc}") from None
    except yaml.YAMLError:
        return None
    return data if isinstance(data, dict) else None


def _items(data: dict, origins: dict[str, str], default_origin: str) -> list[tuple[str, object, str]]:
    """(key, value, origin) of each option in a pose options mapping; a source's section
    (`kiss-icp: {...}`) gives `source.key` items."""
    items = []
    for key, value in data.items():
        origin = origins.get(str(key), default_origin)
        if key in OPTION_MODELS and isinstance(value, dict):
            items += [(f"{key}.{k}", v, origin) for k, v in value.items()]
        else:
            items.append((str(key), value, origin))
    return items


def _top_level_lines(path: Path):
    """(line number, key) of each top-level key of a YAML mapping file."""
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        if line and not line[0].isspace() and not line.startswith("#") and ":" in line:
            yield i, line.split(":", 1)[0].strip().strip("'\"")


def dump_yaml(cfg: BaseModel) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
