"""Where a run's rerun recording keeps what, and how it opens: entity paths and blueprint.

The entity paths that the writer (`pipeline.mapping.recording.RunRecording`) and the
readers (`pipeline.mapping.recording_reader`, `pipeline.mapping.recording_checks`) name,
the entities that hold data at every frame (`entities_per_frame`), the colour maps of the
depth views, and the review layout the recording carries (`make_blueprint`, with the
adaptation row of `adaptation_views`).

Entity layout (entity paths are written without the leading "/"; the viewer
and the chunk reader show them with one):

    world                              ViewCoordinates RDF (static; KITTI cam0 world)
    world/camera                       Transform3D = T_w_cam (camera to world) + Pinhole
    world/camera/image                 EncodedImage JPEG (`jpeg_quality`, the default 90),
                                       or Image (H, W) or (H, W, 3) uint8 (jpeg_quality None)
    world/camera/depth/{fuse,single,multi}
                                       depth, 0 invalid (`depth_encoding`): EncodedDepthImage
                                       16-bit PNG of metres x 256 ("png", the default),
                                       DepthImage uint16 metres x 256 ("uint16") or
                                       DepthImage float32 metres ("float32")
    world/camera/confidence/{single,multi,warp}
                                       Image (H, W) uint8, confidence in [0, 1] x 255 (grey)
    world/camera/depth_error           |d_fuse - gt| metres as the depth maps are stored,
                                       0 where there is no ground truth (colour-mapped)
    world/lidar                        Points3D (N, 3), world frame
    world/map                          Points3D (M, 3) (+ colours), world frame
    world/trajectory/<name>            LineStrips3D of the estimated camera centres
    world/trajectory/ground_truth      LineStrips3D of the ground-truth camera centres
    metrics/abs_rel                    Scalars, per-frame AbsRel of d_fuse
    metrics/pose_status                Scalars, pose status code (PoseStatus values:
                                       0 tracked, 1 recovered, 2 interpolated, 3 lost)
    status/pose                        TextLog, pose status text
    summary                            TextDocument (Markdown), static
    adaptation/loss                    Scalars, the adaptation's loss per step (timeline
                                       `adapt_step`; `log_adaptation`, runs with --adapt)
    adaptation/{before,after}          fused depth of a few frames unadapted / adapted, as
                                       the depth maps are stored

Every per-frame entity is logged on two timelines: `frame` (sequence, the
frame index of the sequence) and `time` (duration, seconds of the sequence's
times.txt).
"""
from __future__ import annotations

import rerun.blueprint as rrb

from slam_adapters.trajectory import PoseStatus

# --------------------------------------------------------------------------------------
# Entity paths
# --------------------------------------------------------------------------------------

WORLD = "world"
CAMERA = "world/camera"
IMAGE = "world/camera/image"
DEPTH_FUSE = "world/camera/depth/fuse"
DEPTH_SINGLE = "world/camera/depth/single"
DEPTH_MULTI = "world/camera/depth/multi"
CONF_SINGLE = "world/camera/confidence/single"
CONF_MULTI = "world/camera/confidence/multi"
CONF_WARP = "world/camera/confidence/warp"
DEPTH_ERROR = "world/camera/depth_error"
LIDAR = "world/lidar"
MAP = "world/map"
TRAJECTORY_ROOT = "world/trajectory"
GROUND_TRUTH_TRAJECTORY = "world/trajectory/ground_truth"
ABS_REL = "metrics/abs_rel"
POSE_STATUS_CODE = "metrics/pose_status"
POSE_STATUS = "status/pose"
#: AFNet-Pose: per frame, the share of its sources that took the module's pose, and the mean
#: SSIM of the warps under the input and under the predicted pose.
POSE_CORRECTION_SHARE = "metrics/pose_correction/predicted_share"
POSE_CORRECTION_SSIM_INPUT = "metrics/pose_correction/ssim_input"
POSE_CORRECTION_SSIM_PREDICTED = "metrics/pose_correction/ssim_predicted"
SUMMARY = "summary"
#: Sequence adaptation: its loss per step and a few frames unadapted / adapted.
ADAPT_LOSS = "adaptation/loss"
ADAPT_BEFORE = "adaptation/before"
ADAPT_AFTER = "adaptation/after"

DEFAULT_TRAJECTORY_NAME = "estimated"

#: The pose-status plot's legend: every `PoseStatus` value (what `metrics/pose_status` logs)
#: and its name in lower case.
POSE_STATUS_LEGEND = ", ".join(f"{int(s)} {s.label}" for s in PoseStatus)

#: Every depth view (the three depth maps, in 2D and as the 3D cloud) uses this colour
#: map over this range (metres), so one colour is one depth in every view and every run:
#: a fixed display range, the one AFNet's protocol scores (1..60 m), whatever the model's
#: own depth range (ModelConfig.min_depth/max_depth: 1..80 m for the shipped model).
DEPTH_COLORMAP = "Turbo"
DEPTH_COLORMAP_RANGE = (1.0, 60.0)
#: The error map |d_fuse - gt| (metres), in its own colour map and fixed range.
ERROR_COLORMAP = "Inferno"
ERROR_COLORMAP_RANGE = (0.0, 5.0)


def status_code(status) -> int:
    """`PoseStatus` value of `status`: a `PoseStatus`, its value or its name (any case);
    ValueError for anything else (`PoseStatus.of`)."""
    return int(PoseStatus.of(status))


def trajectory_entity(name: str) -> str:
    """Entity path of the trajectory of pose source `name`: `world/trajectory/<name>`."""
    name = str(name).strip("/")
    if not name or name == "ground_truth":
        raise ValueError(f"trajectory name {name!r} is empty or reserved for the ground truth")
    return f"{TRAJECTORY_ROOT}/{name}"


def entities_per_frame(trajectory_name: str = DEFAULT_TRAJECTORY_NAME, *,
                       depth_error: bool = False, lidar: bool = False,
                       abs_rel: bool = False) -> tuple[str, ...]:
    """Every entity path that must hold data at every frame of a run.

    `log_frame` always logs the camera, image, depth, confidence and pose status
    entities; the error map, the LiDAR points and AbsRel only where they are
    given (pass True when the run has ground truth / LiDAR at every frame).
    The estimated trajectory holds data at every frame when it is logged per
    frame (or once, statically: static data counts for every frame).
    """
    paths = [CAMERA, IMAGE, DEPTH_FUSE, DEPTH_SINGLE, DEPTH_MULTI,
             CONF_SINGLE, CONF_MULTI, CONF_WARP, POSE_STATUS, POSE_STATUS_CODE,
             trajectory_entity(trajectory_name)]
    if depth_error:
        paths.append(DEPTH_ERROR)
    if lidar:
        paths.append(LIDAR)
    if abs_rel:
        paths.append(ABS_REL)
    return tuple(paths)


#: The entities that hold data at every frame of every run (default trajectory name).
ENTITIES_PER_FRAME: tuple[str, ...] = entities_per_frame()

#: Components that must be present, per entity, at every frame (finer than entity paths).
#: "A|B" means either component will do.
COMPONENTS_PER_FRAME: dict[str, tuple[str, ...]] = {
    CAMERA: ("Transform3D:translation", "Transform3D:mat3x3",
             "Pinhole:image_from_camera", "Pinhole:resolution"),
    IMAGE: ("Image:buffer|EncodedImage:blob",),     # raw, or JPEG (jpeg_quality)
    DEPTH_FUSE: ("DepthImage:buffer|EncodedDepthImage:blob",),   # raw, or PNG (depth_encoding)
    DEPTH_SINGLE: ("DepthImage:buffer|EncodedDepthImage:blob",),
    DEPTH_MULTI: ("DepthImage:buffer|EncodedDepthImage:blob",),
    CONF_SINGLE: ("Image:buffer",),
    CONF_MULTI: ("Image:buffer",),
    CONF_WARP: ("Image:buffer",),
}


# --------------------------------------------------------------------------------------
# Blueprint
# --------------------------------------------------------------------------------------

#: The review layout's views by name, in reading order: what a reviewer looks for.
VIEW_MAP = "Map and trajectories"
VIEW_IMAGE = "Image"
VIEW_DEPTH_FUSE = "Depth fused (m)"
VIEW_DEPTH_SINGLE = "Depth single-view (m)"
VIEW_DEPTH_MULTI = "Depth multi-view (m)"
VIEW_CONF_SINGLE = "Confidence single-view"
VIEW_CONF_MULTI = "Confidence multi-view"
VIEW_CONF_WARP = "Fusion warp confidence"
VIEW_ERROR = "Depth error |d_fuse - gt| (m)"
VIEW_ABS_REL = "AbsRel (fused) per frame"
VIEW_POSE_STATUS = f"Pose status ({POSE_STATUS_LEGEND})"
VIEW_SUMMARY = "Run summary"
VIEW_STATUS_LOG = "Pose status log"
VIEW_NAMES: tuple[str, ...] = (
    VIEW_MAP, VIEW_IMAGE, VIEW_DEPTH_FUSE, VIEW_DEPTH_SINGLE, VIEW_DEPTH_MULTI,
    VIEW_CONF_SINGLE, VIEW_CONF_MULTI, VIEW_CONF_WARP, VIEW_ERROR, VIEW_ABS_REL,
    VIEW_POSE_STATUS, VIEW_SUMMARY, VIEW_STATUS_LOG)
#: The views a run that adapted adds (`make_blueprint(adaptation=True)`). The loss is on
#: its own timeline, so its plot fills when the time panel shows `adapt_step`.
VIEW_ADAPT_LOSS = "Adaptation loss per step (timeline adapt_step)"
VIEW_ADAPT_BEFORE = "Fused depth unadapted (m)"
VIEW_ADAPT_AFTER = "Fused depth adapted (m)"
ADAPTATION_VIEW_NAMES: tuple[str, ...] = (VIEW_ADAPT_LOSS, VIEW_ADAPT_BEFORE, VIEW_ADAPT_AFTER)


def adaptation_views() -> rrb.Horizontal:
    """The adaptation row (`ADAPTATION_VIEW_NAMES`): the loss over the steps, then the
    compared frames' fused depth unadapted and adapted side by side (the depth colour map
    and range of every depth view)."""
    return rrb.Horizontal(
        rrb.TimeSeriesView(name=VIEW_ADAPT_LOSS, origin=f"/{ADAPT_LOSS}",
                           plot_legend=rrb.PlotLegend(visible=False)),
        rrb.Spatial2DView(name=VIEW_ADAPT_BEFORE, origin=f"/{ADAPT_BEFORE}"),
        rrb.Spatial2DView(name=VIEW_ADAPT_AFTER, origin=f"/{ADAPT_AFTER}"),
        column_shares=[2, 2, 2],
        name="Adaptation",
    )


def make_blueprint(adaptation: bool = False) -> rrb.Blueprint:
    """The review layout (`VIEW_NAMES`), usable without touching it; with `adaptation`, a
    last row of `adaptation_views()` (`ADAPTATION_VIEW_NAMES`).

    Top left, the 3D map: the growing TSDF map, the estimated and ground-truth
    trajectories, the LiDAR scan and the current camera (frustum, image, fused
    depth cloud). Top right, the current frame's 2D maps: image, the three depth
    maps (one colour map, one range: `DEPTH_COLORMAP` over `DEPTH_COLORMAP_RANGE`), the
    three confidences (grey, 0..1) and the depth error (`ERROR_COLORMAP_RANGE`). Bottom:
    AbsRel and the pose status over the frames, the run's summary (shown first)
    and the pose-status log.
    """

    def view2d(name: str, entity: str) -> rrb.Spatial2DView:
        # Origin at the pinhole so every 2D view lives in the camera's image space.
        return rrb.Spatial2DView(name=name, origin=CAMERA, contents=f"/{entity}")

    world = rrb.Spatial3DView(
        name=VIEW_MAP,
        origin=WORLD,
        contents=[
            "+ $origin/**",
            # One depth cloud in 3D (the fused one); the other 2D maps stay out of
            # the frustum so it shows only the image.
            f"- /{DEPTH_SINGLE}",
            f"- /{DEPTH_MULTI}",
            f"- /{CAMERA}/confidence/**",
            f"- /{DEPTH_ERROR}",
        ],
    )
    frame = rrb.Grid(
        view2d(VIEW_IMAGE, IMAGE),
        view2d(VIEW_DEPTH_FUSE, DEPTH_FUSE),
        view2d(VIEW_DEPTH_SINGLE, DEPTH_SINGLE),
        view2d(VIEW_DEPTH_MULTI, DEPTH_MULTI),
        view2d(VIEW_CONF_SINGLE, CONF_SINGLE),
        view2d(VIEW_CONF_MULTI, CONF_MULTI),
        view2d(VIEW_CONF_WARP, CONF_WARP),
        view2d(VIEW_ERROR, DEPTH_ERROR),
        grid_columns=2,
        name="Current frame",
    )
    codes = [int(s) for s in PoseStatus]
    plots = rrb.Horizontal(
        rrb.TimeSeriesView(name=VIEW_ABS_REL, origin=f"/{ABS_REL}",
                           plot_legend=rrb.PlotLegend(visible=False)),
        rrb.TimeSeriesView(name=VIEW_POSE_STATUS, origin=f"/{POSE_STATUS_CODE}",
                           axis_y=rrb.ScalarAxis(range=(min(codes) - 0.5, max(codes) + 0.5)),
                           plot_legend=rrb.PlotLegend(visible=False)),
        rrb.Tabs(
            rrb.TextDocumentView(name=VIEW_SUMMARY, origin=f"/{SUMMARY}"),
            rrb.TextLogView(name=VIEW_STATUS_LOG, origin=f"/{POSE_STATUS}"),
            active_tab=0,
        ),
        column_shares=[2, 2, 2],
    )
    rows = [rrb.Horizontal(world, frame, column_shares=[3, 2]), plots]
    if adaptation:
        rows.append(adaptation_views())
    return rrb.Blueprint(
        rrb.Vertical(*rows, row_shares=[3, 1, 1][:len(rows)]),
        # The recordings list stays open (several runs are compared by switching
        # there); the selection panel would only take room from the views.
        rrb.BlueprintPanel(state="expanded"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )
