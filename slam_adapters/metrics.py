"""Trajectory metrics: Umeyama alignment, ATE, RPE and the KITTI devkit segment errors.

Protocols (../shared/DESIGN.md):

- ATE: RMSE (and mean, median, max) of the translation error after a Umeyama
  alignment of the positions, SE(3) for metric sources and Sim(3) for monocular
  ones. This is evo's `evo_ape --align [--correct_scale]` and kiss-icp's ATE.
- RPE: the error of relative motions over `delta` frames, translation (m) and
  rotation (deg), as evo's `evo_rpe` with `--delta N --delta_unit f`.
- KITTI segment errors: the official devkit (`evaluate_odometry.cpp`): for every
  10th start frame and every length in 100, 200, .., 800 m of ground-truth path,
  the end frame is the first whose path distance exceeds start + length; the
  error pose is `inv(inv(E_a) E_b) @ inv(G_a) G_b` and its translation norm and
  rotation angle are divided by the length. The figures are means over all
  (start, length) pairs: translation in %, rotation in deg/100 m. No alignment.

Inputs are `Trajectory` objects or (N, 4, 4) arrays of `T_w_cam0`; estimate and
ground truth have the same frame count (frame i with frame i), unless `frames` (M,)
gives the frame numbers of an estimate's M poses in the ground truth's N (a file that
holds some frames only: `Trajectory.held`).

Conventions (`convention=`; docs/conventions.md):

- 'afmap' (the default): rotation angles by atan2 of the sine and cosine of the
  rotation (exact near 0, where acos of the trace loses half the digits); segments
  start at every 10th scored pose (array index 0, 10, 20 of the held poses) and end at
  the first held frame beyond start + length of ground-truth path.
- 'devkit': the KITTI devkit's `evaluate_odometry.cpp` as kitti-odom-eval runs it:
  rotation error acos(max(min((trace - 1) / 2, 1), -1)) of the unaligned error pose,
  poses inverted as general matrices, the RPE error pose inv(dG) dE as kitti-odom-eval's;
  segments start at frame numbers 0, 10, 20 of the ground truth and end at the first
  ground-truth frame beyond start + length; a pair whose start or end frame the
  estimate does not hold is skipped. In float64 (the devkit computes in float32).

On an estimate with every frame, the two differ in the rotation formula only.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from afmap_core.errors import PoseError
from slam_adapters.rotations import invert, rotation_angle
from slam_adapters.trajectory import Trajectory

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
CONVENTIONS = ("afmap", "devkit")


def _angle(R: np.ndarray, convention: str) -> np.ndarray:
    """Rotation angles (radians) of (..., 3, 3) by the convention's formula."""
    if convention == "devkit":
        c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
        return np.arccos(np.clip(c, -1.0, 1.0))
    if convention != "afmap":
        raise ValueError(f"metric convention {convention!r}; expected one of {CONVENTIONS}")
    return rotation_angle(R)


def _inverse(convention: str):
    """The devkit inverts poses as general matrices, we as rigid ones (R^T): the same up
    to the rounding of a file's rotations (1e-7 in KITTI's own)."""
    return np.linalg.inv if convention == "devkit" else invert


def _subset(est, gt, frames) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(E (M, 4, 4), G (N, 4, 4), frames (M,)) with frames checked (all of G's by default)."""
    if frames is None:
        E, G = _pair(est, gt)
        return E, G, np.arange(len(E))
    E, G = _poses(est), _poses(gt)
    frames = np.asarray(frames, dtype=np.int64)
    if (E.ndim != 3 or E.shape[1:] != (4, 4) or G.ndim != 3 or G.shape[1:] != (4, 4)
            or frames.shape != (len(E),)):
        raise PoseError(f"estimate (M, 4, 4), ground truth (N, 4, 4) and frames (M,); got "
                        f"{E.shape}, {G.shape} and {frames.shape}")
    if len(frames) and (np.any(np.diff(frames) <= 0) or frames[0] < 0 or frames[-1] >= len(G)):
        raise PoseError(f"frames must increase within 0..{len(G) - 1}")
    return E, G, frames


def _poses(x) -> np.ndarray:
    return x.poses if isinstance(x, Trajectory) else np.asarray(x, dtype=np.float64)


def _pair(est, gt) -> tuple[np.ndarray, np.ndarray]:
    E, G = _poses(est), _poses(gt)
    if E.shape != G.shape or E.ndim != 3 or E.shape[1:] != (4, 4):
        raise PoseError(f"estimate and ground truth must both be (N, 4, 4) with the same N; got "
                        f"{E.shape} and {G.shape}")
    return E, G


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> np.ndarray:
    """(4, 4) similarity S minimising sum |dst_i - S(src_i)|^2 (Umeyama 1991).

    src, dst: (N, 3). S = [s R | t]; s = 1 unless with_scale.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise PoseError(f"umeyama needs two (N, 3) point sets; got {src.shape} and {dst.shape}")
    if len(src) < 3:
        raise PoseError(f"umeyama needs at least 3 point pairs; got {len(src)}")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    var_s = float((xs ** 2).sum() / len(src))
    if with_scale:
        if var_s < 1e-18:
            raise PoseError("Sim(3) alignment of a trajectory that does not move: the scale is "
                            "undetermined")
        s = float(np.trace(np.diag(D) @ S) / var_s)
    else:
        s = 1.0
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = mu_d - s * R @ mu_s
    return T


def apply_similarity(S: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Poses moved by the similarity S = [s R | t]: rotation R @ R_i, position s R t_i + t."""
    s = float(np.cbrt(np.linalg.det(S[:3, :3])))
    R = S[:3, :3] / s
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, :3, :3] = R @ out[:, :3, :3]
    out[:, :3, 3] = out[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    return out


def align_poses(est, gt, mode: str = "se3", mask: np.ndarray | None = None
          ) -> tuple[np.ndarray, np.ndarray]:
    """(aligned estimate poses, S) with mode 'se3', 'sim3' or 'none'.

    mask: (N,) bool of the frames that enter the fit (all by default); all frames are moved.
    """
    E, G = _pair(est, gt)
    if mode == "none":
        return E.copy(), np.eye(4)
    if mode not in ("se3", "sim3"):
        raise ValueError(f"alignment mode {mode!r}; expected 'se3', 'sim3' or 'none'")
    m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
    S = umeyama(E[m, :3, 3], G[m, :3, 3], with_scale=mode == "sim3")
    return apply_similarity(S, E), S


def default_alignment(est) -> str:
    """The protocol's alignment for a trajectory: SE(3) if metric, Sim(3) if not."""
    return "se3" if not isinstance(est, Trajectory) or est.metric else "sim3"


@dataclass(frozen=True)
class ErrorStats:
    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    count: int

    @classmethod
    def of(cls, e: np.ndarray) -> "ErrorStats":
        e = np.asarray(e, dtype=np.float64)
        if e.size == 0:
            raise PoseError("no error values to summarise (empty trajectory or no pairs)")
        return cls(float(np.sqrt(np.mean(e ** 2))), float(e.mean()), float(np.median(e)),
                   float(e.std()), float(e.min()), float(e.max()), int(e.size))


@dataclass(frozen=True)
class AteResult:
    """Absolute trajectory error, metres. alignment: the S applied; scale its scale factor."""

    rmse: float
    mean: float
    median: float
    max: float
    std: float
    count: int
    align: str
    scale: float
    rotation_rmse_deg: float
    alignment: np.ndarray

    def as_dict(self) -> dict:
        d = asdict(self)
        d["alignment"] = self.alignment.tolist()
        return d


def ate(est, gt, align: str = "auto", mask: np.ndarray | None = None) -> AteResult:
    """Absolute trajectory error of the translation after alignment.

    align: 'se3', 'sim3', 'none', or 'auto' (SE(3) for metric trajectories, Sim(3) otherwise).
    mask: (N,) bool of the frames to align and score (all by default).
    """
    mode = default_alignment(est) if align == "auto" else align
    aligned, S = align_poses(est, gt, mode, mask)
    G = _poses(gt)
    m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
    e = np.linalg.norm(aligned[m, :3, 3] - G[m, :3, 3], axis=1)
    rot = rotation_angle(np.swapaxes(aligned[m, :3, :3], 1, 2) @ G[m, :3, :3])
    st = ErrorStats.of(e)
    scale = float(np.cbrt(np.linalg.det(S[:3, :3])))
    return AteResult(st.rmse, st.mean, st.median, st.max, st.std, st.count, mode, scale,
                     float(np.degrees(np.sqrt(np.mean(rot ** 2)))), S)


@dataclass(frozen=True)
class RpeResult:
    """Relative pose error over `delta` frames: translation (m) and rotation (deg)."""

    delta: int
    translation: ErrorStats
    rotation_deg: ErrorStats

    def as_dict(self) -> dict:
        return asdict(self)


def rpe(est, gt, delta: int = 1, frames: np.ndarray | None = None,
        convention: str = "afmap") -> RpeResult:
    """Relative pose error over pairs of frames (f, f + delta), without alignment.

    frames: the frame numbers of est's poses in gt (all by default); pairs need both
    frames held. convention: the rotation formula ('afmap' atan2, 'devkit' acos of the
    trace). For a monocular trajectory, Sim(3)-align it first (`align_poses(est, gt,
    'sim3')`).
    """
    E, G, frames = _subset(est, gt, frames)
    if delta < 1 or delta >= len(G):
        raise PoseError(f"RPE delta {delta} frames; expected 1 .. {len(G) - 1}")
    k = np.searchsorted(frames, frames + delta)
    ok = k < len(frames)
    ok[ok] = frames[k[ok]] == frames[ok] + delta
    a, b = np.nonzero(ok)[0], k[ok]
    if a.size == 0:
        raise PoseError(f"RPE delta {delta} frames: the estimate holds no two frames {delta} "
                        "apart")
    inv = _inverse(convention)
    dE = inv(E[a]) @ E[b]
    dG = inv(G[frames[a]]) @ G[frames[b]]
    # kitti-odom-eval's compute_RPE: inv(gt_rel) @ pred_rel (the same norms and angles as
    # ours for rigid poses; a file's rounded rotations make them differ at 1e-7).
    err = inv(dG) @ dE if convention == "devkit" else invert(dE) @ dG
    return RpeResult(delta, ErrorStats.of(np.linalg.norm(err[:, :3, 3], axis=1)),
                     ErrorStats.of(np.degrees(_angle(err[:, :3, :3], convention))))


@dataclass(frozen=True)
class SegmentErrors:
    """KITTI devkit figures. translation_percent: mean t_err x 100; rotation_deg_per_100m:
    mean r_err in deg/m x 100. per_length: length -> (t %, r deg/100 m, pairs)."""

    translation_percent: float
    rotation_deg_per_100m: float
    count: int
    per_length: dict[float, tuple[float, float, int]]

    def as_dict(self) -> dict:
        return {"translation_percent": self.translation_percent,
                "rotation_deg_per_100m": self.rotation_deg_per_100m, "count": self.count,
                "per_length": {str(k): list(v) for k, v in self.per_length.items()}}


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """(N,) path distance from frame 0 along the positions (the devkit's `dist`)."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def kitti_segment_errors(est, gt, lengths=KITTI_LENGTHS, step: int = 10,
                         frames: np.ndarray | None = None,
                         convention: str = "afmap") -> SegmentErrors:
    """The KITTI odometry devkit's translation (%) and rotation (deg/100 m) errors.

    frames: the frame numbers of est's poses in gt (all by default). convention: where
    segments start and end and the rotation formula (module docstring). Raises PoseError
    when no segment fits (the ground-truth path is shorter than the shortest length).
    """
    E, G, frames = _subset(est, gt, frames)
    dist = trajectory_distances(G)
    if convention == "devkit":
        first = np.arange(0, len(G), step)  # frame numbers
    else:
        _angle(np.eye(3), convention)  # checks the name
        first = frames[::step]
    held = np.zeros(len(G), dtype=bool)
    held[frames] = True
    index = np.full(len(G), -1)
    index[frames] = np.arange(len(frames))
    t_all, r_all, per_length = [], [], {}
    for length in lengths:
        # The devkit's lastFrameFromSegmentLength: first i with dist[i] > dist[first] + len.
        if convention == "devkit":
            last = np.searchsorted(dist, dist[first] + length, side="right")
            ok = last < len(G)
            ok[ok] = held[first[ok]] & held[last[ok]]
        else:
            k = np.searchsorted(dist[frames], dist[first] + length, side="right")
            ok = k < len(frames)
            last = frames[np.minimum(k, len(frames) - 1)]
        a, b = index[first[ok]], index[last[ok]]
        if a.size == 0:
            continue
        inv = _inverse(convention)
        dE = inv(E[a]) @ E[b]
        dG = inv(G[frames[a]]) @ G[frames[b]]
        err = inv(dE) @ dG
        t = np.linalg.norm(err[:, :3, 3], axis=1) / length
        r = _angle(err[:, :3, :3], convention) / length
        t_all.append(t)
        r_all.append(r)
        per_length[float(length)] = (float(100 * t.mean()), float(np.degrees(r.mean()) * 100),
                                     int(a.size))
    if not t_all:
        raise PoseError(f"the ground-truth path is {dist[-1]:.1f} m long, shorter than the "
                        f"shortest KITTI segment ({min(lengths):.0f} m): no segment errors")
    t_all, r_all = np.concatenate(t_all), np.concatenate(r_all)
    return SegmentErrors(float(100 * t_all.mean()), float(np.degrees(r_all.mean()) * 100),
                         int(t_all.size), per_length)


def drift(est, gt, frames: np.ndarray | None = None) -> dict[str, float]:
    """End-point drift without alignment: translation in m and % of the ground-truth path,
    rotation in deg. Both trajectories are taken relative to their first frames (the first
    and last held frames where `frames` is given)."""
    E, G, frames = _subset(est, gt, frames)
    dE = invert(E[0]) @ E[-1]
    dG = invert(G[frames[0]]) @ G[frames[-1]]
    err = invert(dE) @ dG
    dist = trajectory_distances(G)
    length = float(dist[frames[-1]] - dist[frames[0]])
    t = float(np.linalg.norm(err[:3, 3]))
    return {"translation_m": t, "translation_percent": 100 * t / length if length > 0 else 0.0,
            "rotation_deg": float(np.degrees(rotation_angle(err[:3, :3]))),
            "path_length_m": length}


def scale_error(est, gt, frames: np.ndarray | None = None) -> dict[str, float]:
    """Scale of an unaligned trajectory: its path length over the ground truth's between
    the same (held) frames, as a ratio and in % (+6 %: 6 % too long). The figure a Sim(3)
    alignment hides; for metric sources it is the scale drift."""
    E, G, frames = _subset(est, gt, frames)
    est_len = float(np.linalg.norm(np.diff(E[:, :3, 3], axis=0), axis=1).sum())
    gt_len = float(np.linalg.norm(np.diff(G[frames, :3, 3], axis=0), axis=1).sum())
    if gt_len <= 0:
        raise PoseError("the ground truth does not move: no scale error")
    return {"path_ratio": est_len / gt_len, "percent": 100 * (est_len / gt_len - 1),
            "path_length": est_len, "gt_path_length_m": gt_len}


def evaluate(est: Trajectory, gt, convention: str = "afmap") -> dict:
    """Every trajectory figure of `est` against ground truth, as a JSON-ready dict.

    ATE with the protocol's alignment (SE(3) metric, Sim(3) monocular) and, for a
    monocular trajectory, SE(3) too, the unaligned scale error and the end-point drift of
    the unaligned trajectory (what Sim(3) hides);
    RPE over 1 frame (mean and RMSE); end-point drift; KITTI segment errors where the path
    reaches 100 m (else None). Only the frames `est.held` marks are scored (all by
    default); frames flagged LOST among them are scored like the others: a source must
    not hide them. convention: 'afmap' or 'devkit' (module docstring); with 'devkit' the
    RPE rotation is taken on the unaligned estimate.
    """
    G = _poses(gt)
    if len(est) != len(G):
        raise PoseError(f"estimate has {len(est)} poses, ground truth {len(G)}")
    frames = np.arange(len(est)) if est.held is None else np.flatnonzero(est.held)
    E = est.poses[frames]
    mode = default_alignment(est)
    out = {"frames": len(est), "scored_frames": int(len(frames)), "source": est.source,
           "metric": est.metric, "status": est.status_counts(), "convention": convention}
    out["ate"] = ate(E, G[frames], align=mode).as_dict()
    if not est.metric:
        out["ate_se3"] = ate(E, G[frames], align="se3").as_dict()
        out["scale_error"] = scale_error(E, G, frames)
        out["drift_unaligned"] = drift(E, G, frames)
    aligned = align_poses(E, G[frames], mode)[0] if mode == "sim3" else E
    out["rpe"] = None
    if len(frames) > 1:
        try:
            r = rpe(aligned, G, 1, frames, convention)
            if convention == "devkit" and mode == "sim3":
                r = RpeResult(1, r.translation, rpe(E, G, 1, frames, convention).rotation_deg)
            out["rpe"] = r.as_dict()
        except PoseError:
            pass  # no two consecutive frames held (keyframes only)
    out["drift"] = drift(aligned, G, frames)
    try:
        out["kitti"] = kitti_segment_errors(aligned, G, frames=frames,
                                            convention=convention).as_dict()
    except PoseError:
        out["kitti"] = None
    return out
