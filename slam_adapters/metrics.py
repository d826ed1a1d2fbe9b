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
ground truth must have the same frame count (frame i with frame i).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from pipeline.errors import PoseError
from slam_adapters.rotations import invert, rotation_angle
from slam_adapters.trajectory import Trajectory

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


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


def rpe(est, gt, delta: int = 1) -> RpeResult:
    """Relative pose error over pairs (i, i + delta) of frames, without alignment.

    For a monocular trajectory, Sim(3)-align it first (`align_poses(est, gt, 'sim3')`).
    """
    E, G = _pair(est, gt)
    if delta < 1 or delta >= len(E):
        raise PoseError(f"RPE delta {delta} frames; expected 1 .. {len(E) - 1}")
    dE = invert(E[:-delta]) @ E[delta:]
    dG = invert(G[:-delta]) @ G[delta:]
    err = invert(dE) @ dG
    return RpeResult(delta, ErrorStats.of(np.linalg.norm(err[:, :3, 3], axis=1)),
                     ErrorStats.of(np.degrees(rotation_angle(err[:, :3, :3]))))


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


def kitti_segment_errors(est, gt, lengths=KITTI_LENGTHS, step: int = 10) -> SegmentErrors:
    """The KITTI odometry devkit's translation (%) and rotation (deg/100 m) errors.

    Raises PoseError when the ground-truth path is shorter than the shortest length
    (there is then no segment to score).
    """
    E, G = _pair(est, gt)
    dist = trajectory_distances(G)
    first = np.arange(0, len(G), step)
    t_all, r_all, per_length = [], [], {}
    for length in lengths:
        # The devkit's lastFrameFromSegmentLength: first i with dist[i] > dist[first] + len.
        last = np.searchsorted(dist, dist[first] + length, side="right")
        ok = last < len(G)
        a, b = first[ok], last[ok]
        if a.size == 0:
            continue
        dE = invert(E[a]) @ E[b]
        dG = invert(G[a]) @ G[b]
        err = invert(dE) @ dG
        t = np.linalg.norm(err[:, :3, 3], axis=1) / length
        r = rotation_angle(err[:, :3, :3]) / length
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


def drift(est, gt) -> dict[str, float]:
    """End-point drift without alignment: translation in m and % of the ground-truth path,
    rotation in deg. Both trajectories are taken relative to their first frames."""
    E, G = _pair(est, gt)
    dE = invert(E[0]) @ E[-1]
    dG = invert(G[0]) @ G[-1]
    err = invert(dE) @ dG
    length = float(trajectory_distances(G)[-1])
    t = float(np.linalg.norm(err[:3, 3]))
    return {"translation_m": t, "translation_percent": 100 * t / length if length > 0 else 0.0,
            "rotation_deg": float(np.degrees(rotation_angle(err[:3, :3]))),
            "path_length_m": length}


def evaluate(est: Trajectory, gt) -> dict:
    """Every trajectory figure of `est` against ground truth, as a JSON-ready dict.

    ATE with the protocol's alignment (SE(3) metric, Sim(3) monocular) and, for a
    monocular trajectory, SE(3) too (its scale error shows there); RPE over 1 frame;
    end-point drift; KITTI segment errors where the path reaches 100 m (else None).
    Frames flagged LOST are scored like the others: a source must not hide them.
    """
    out = {"frames": len(est), "source": est.source, "metric": est.metric,
           "status": est.status_counts()}
    out["ate"] = ate(est, gt).as_dict()
    if not est.metric:
        out["ate_se3"] = ate(est, gt, align="se3").as_dict()
    mode = default_alignment(est)
    aligned = align_poses(est, gt, mode)[0] if mode == "sim3" else _poses(est)
    if len(est) > 1:
        out["rpe"] = rpe(aligned, gt, 1).as_dict()
    out["drift"] = drift(aligned, gt)
    try:
        out["kitti"] = kitti_segment_errors(aligned, gt).as_dict()
    except PoseError:
        out["kitti"] = None
    return out
