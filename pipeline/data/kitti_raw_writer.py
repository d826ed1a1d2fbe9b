"""Writing any sequence in the KITTI raw layout (the raw reader's inverse).

`write_raw_drive` takes a sequence (a `KittiSequence`, e.g. one from the
synthetic generator, or a `KittiRawDrive`) and writes
`<out>/<date>/calib_*.txt` and `<out>/<date>/<date>_drive_NNNN_sync/` as
KITTI distributes raw drives, so that `KittiRawDrive` reads it back with the
same calibration, images, scans, times and ground-truth poses:

- calib_cam_to_cam.txt: `P_rect_0i` = the sequence's `P[i]`, `R_rect_00` = I
  (the sequence is already rectified), K = P[:, :3], no distortion.
- calib_velo_to_cam.txt: R, T of the sequence's `Tr`; a sequence without one
  gets KITTI's usual axes (the OXTS chain needs it), but no velodyne folder.
- calib_imu_to_velo.txt: a made-up IMU mount (`IMU_IN_VELO`, no rotation,
  the translation of KITTI's 2011-09-26 rig rounded).
- oxts/data: the ground-truth poses turned into latitude, longitude, altitude,
  roll, pitch, yaw by inverting the KITTI devkit's Mercator conversion around
  `ORIGIN` (Karlsruhe), with velocities, accelerations and angular rates from
  finite differences (plausible, not used by the reader).

Numbers are written with full float64 precision (`repr`), so poses read back
agree to well below a micrometre.
"""
from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from afmap_core import kitti_io
from afmap_core.atomic import write_text
from afmap_core.calibration import Calibration
from afmap_core.errors import DataError
from afmap_core.kitti_raw import (CAM_TO_CAM, EARTH_RADIUS_M, IMU_TO_VELO, VELO_TO_CAM, VELODYNE,
                                  KittiRawDrive, oxts_rotation, raw_frame_name)

ORIGIN = (49.011, 8.4236, 112.0)  # lat, lon (deg), alt (m) of frame 0: Karlsruhe
HEADING_DEG = 30.0  # yaw of frame 0's IMU, east = 0, counter-clockwise
START = "13:02:25"  # clock time of frame 0
IMU_IN_VELO = np.array([-0.81, 0.32, -0.80])  # T_velo_imu translation (m), R = I
# KITTI's velodyne-to-camera axes (x forward, y left, z up -> x right, y down, z forward),
# for sequences that have no Tr.
DEFAULT_CAM_VELO = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08],
                             [1.0, 0.0, 0.0, -0.27], [0.0, 0.0, 0.0, 1.0]])
GRAVITY = 9.81
# pos_accuracy vel_accuracy navstat numsats posmode velmode orimode of a good RTK fix.
OXTS_STATUS = "0.02 0.02 4 10 4 4 6"


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def format_cam_to_cam(calib: Calibration, sizes: dict[int, tuple[int, int]]) -> str:
    """calib_cam_to_cam.txt of a rectified calibration (R_rect = I); sizes: (w, h) per camera."""
    lines = ["calib_time: 01-Jan-2012 00:00:00", "corner_dist: 9.950000e-02"]
    for cam in sorted(set(calib.cameras) | {0}):
        if cam not in calib.P:  # R_rect_00 is always needed: it defines rectified cam0
            lines.append(f"R_rect_00: {_fmt(np.eye(3))}")
            continue
        P = calib.P[cam]
        w, h = sizes.get(cam, next(iter(sizes.values()), (1242, 375)))
        lines += [f"S_0{cam}: {_fmt([w, h])}", f"K_0{cam}: {_fmt(P[:, :3])}",
                  f"D_0{cam}: {_fmt(np.zeros(5))}", f"R_0{cam}: {_fmt(np.eye(3))}",
                  f"T_0{cam}: {_fmt(calib.T_cam_cam0(cam)[:3, 3])}",
                  f"S_rect_0{cam}: {_fmt([w, h])}", f"R_rect_0{cam}: {_fmt(np.eye(3))}",
                  f"P_rect_0{cam}: {_fmt(P)}"]
    return "\n".join(lines) + "\n"


def format_rigid(T: np.ndarray) -> str:
    """calib_velo_to_cam.txt / calib_imu_to_velo.txt text of a (4, 4) transform."""
    return (f"calib_time: 01-Jan-2012 00:00:00\nR: {_fmt(T[:3, :3])}\nT: {_fmt(T[:3, 3])}\n"
            "delta_f: 0.0 0.0\ndelta_c: 0.0 0.0\n")


def format_timestamps(times: np.ndarray, date: str) -> str:
    """KITTI raw timestamps ('YYYY-MM-DD HH:MM:SS.nnnnnnnnn') of `times` s after START."""
    t0 = datetime.strptime(f"{date.replace('_', '-')} {START}", "%Y-%m-%d %H:%M:%S")
    base = int(t0.replace(tzinfo=timezone.utc).timestamp())
    lines = []
    for t in np.asarray(times, dtype=np.float64) - float(times[0]):
        ns = int(round(t * 1e9))
        sec, frac = divmod(ns, 10**9)
        stamp = datetime.fromtimestamp(base + sec, timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
        lines.append(f"{stamp}.{frac:09d}\n")
    return "".join(lines)


def _euler(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with `R = Rz(yaw) Ry(pitch) Rx(roll)`."""
    roll = np.arctan2(R[2, 1], R[2, 2])
    pitch = np.arctan2(-R[2, 0], np.hypot(R[2, 1], R[2, 2]))
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return float(roll), float(pitch), float(yaw)


def poses_to_oxts(T_w_cam0: np.ndarray, times: np.ndarray, T_cam0_imu: np.ndarray,
                  origin: tuple[float, float, float] = ORIGIN,
                  heading_deg: float = HEADING_DEG) -> np.ndarray:
    """(N, 30) OXTS values whose devkit conversion gives back `T_w_cam0` (N, 4, 4).

    Frame 0's IMU is placed at `origin` (lat, lon in degrees, alt in m), level, with
    yaw `heading_deg`; the Mercator scale is that of its latitude, as the reader uses.
    """
    T_w_cam0 = np.asarray(T_w_cam0, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    start = np.eye(4)
    start[:3, :3] = oxts_rotation(0.0, 0.0, np.deg2rad(heading_deg))
    # Mercator world (shifted to frame 0's IMU) <- the sequence's world.
    A = start @ np.linalg.inv(T_w_cam0[0] @ T_cam0_imu)
    T_w_imu = A @ T_w_cam0 @ T_cam0_imu
    lat0, lon0, alt0 = origin
    scale = np.cos(np.deg2rad(lat0))
    r = scale * EARTH_RADIUS_M
    mx = r * np.deg2rad(lon0) + T_w_imu[:, 0, 3]
    my = r * np.log(np.tan(np.deg2rad(90.0 + lat0) / 2.0)) + T_w_imu[:, 1, 3]
    out = np.zeros((len(T_w_cam0), 30))
    out[:, 0] = np.rad2deg(2.0 * np.arctan(np.exp(my / r))) - 90.0
    out[:, 1] = np.rad2deg(mx / r)
    out[:, 2] = alt0 + T_w_imu[:, 2, 3]
    out[:, 3:6] = [_euler(T[:3, :3]) for T in T_w_imu]
    # Velocities, accelerations and angular rates: finite differences (plausible values;
    # the reader takes poses from lat/lon/alt/roll/pitch/yaw only).
    n = len(times)
    p = T_w_imu[:, :3, 3]
    v = np.gradient(p, times, axis=0) if n > 1 else np.zeros_like(p)
    a = np.gradient(v, times, axis=0) if n > 1 else np.zeros_like(p)
    R = T_w_imu[:, :3, :3]
    v_body = np.einsum("nji,nj->ni", R, v)
    a_body = np.einsum("nji,nj->ni", R, a + [0.0, 0.0, GRAVITY])
    w = np.zeros((n, 3))
    for k in range(n - 1):
        dR = R[k].T @ R[k + 1]
        w[k] = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (
            2.0 * (times[k + 1] - times[k]))
    if n > 1:
        w[-1] = w[-2]
    out[:, 6], out[:, 7] = v[:, 1], v[:, 0]  # vn, ve
    out[:, 8:11] = v_body  # vf vl vu
    out[:, 11:14] = a_body  # ax ay az
    out[:, 14:17] = a_body  # af al au
    out[:, 17:20] = w  # wx wy wz
    out[:, 20:23] = w  # wf wl wu
    out[:, 23:30] = [float(v) for v in OXTS_STATUS.split()]
    return out


def format_oxts_line(values: np.ndarray) -> str:
    head = " ".join(repr(float(v)) for v in values[:6])
    rest = " ".join(f"{v:.10g}" for v in values[6:25])
    status = " ".join(str(int(v)) for v in values[25:])
    return f"{head} {rest} {status}\n"


def write_raw_drive(seq, out_dir: str | Path, date: str = "2011_09_26", drive: int = 0,
                    progress: bool = False) -> KittiRawDrive:
    """Write `seq` as `<out_dir>/<date>/<date>_drive_<drive:04d>_sync` and return it read back.

    seq: a KittiSequence (or KittiRawDrive). Every camera with images, the scans
    (where the sequence has LiDAR), timestamps for each sensor and, where the sequence
    has ground truth, OXTS. A drive folder that already holds files is a DataError
    (nothing is overwritten); calib files of the date folder are shared by its drives
    and must match.
    """
    from tqdm import tqdm

    try:
        datetime.strptime(date, "%Y_%m_%d")
    except ValueError:
        raise DataError(f"date {date!r} is not a KITTI raw date; expected YYYY_MM_DD, "
                        "e.g. 2011_09_26") from None
    if not isinstance(drive, (int, np.integer)) or not 0 <= drive <= 9999:
        raise DataError(f"drive number {drive!r} is not 0..9999")
    date_dir = Path(out_dir) / date
    path = date_dir / f"{date}_drive_{int(drive):04d}_sync"
    if path.is_dir() and any(path.iterdir()):
        raise DataError("drive folder already holds files; nothing was overwritten (choose "
                        "another --out or drive number, or remove the folder)", path)
    calib = seq.calib
    T_cam0_velo = calib.T_cam0_velo if calib.T_cam0_velo is not None else DEFAULT_CAM_VELO
    T_velo_imu = np.eye(4)
    T_velo_imu[:3, 3] = IMU_IN_VELO
    sizes = {cam: seq.image_size(cam) for cam in seq.cameras}
    texts = {CAM_TO_CAM: format_cam_to_cam(calib, sizes), VELO_TO_CAM: format_rigid(T_cam0_velo),
             IMU_TO_VELO: format_rigid(T_velo_imu)}
    for name, text in texts.items():
        target = date_dir / name
        if target.is_file() and target.read_text() != text:
            raise DataError("a calibration file of another rig is already in this date folder; "
                            "nothing was overwritten (drives of one date share their calibration)",
                            target)
    for name, text in texts.items():
        write_text(date_dir / name, text)

    stamps = format_timestamps(seq.times, date)
    lidar = seq.has_lidar
    for i in tqdm(range(len(seq)), desc=f"raw {path.name}", unit="frame", disable=not progress,
                  dynamic_ncols=True):
        name = raw_frame_name(i)
        for cam in seq.cameras:
            kitti_io.write_image(path / f"image_0{cam}" / "data" / f"{name}.png", seq.image(i, cam))
        if lidar:
            kitti_io.write_scan(path / VELODYNE / "data" / f"{name}.bin", seq.scan(i))
    for cam in seq.cameras:
        write_text(path / f"image_0{cam}" / "timestamps.txt", stamps)
    if lidar:
        for kind in ("timestamps", "timestamps_start", "timestamps_end"):
            write_text(path / VELODYNE / f"{kind}.txt", stamps)
    if seq.gt_poses is not None:
        oxts = poses_to_oxts(seq.gt_poses, seq.times, T_cam0_velo @ T_velo_imu)
        for i, values in enumerate(oxts):
            write_text(path / "oxts" / "data" / f"{raw_frame_name(i)}.txt", format_oxts_line(values))
        write_text(path / "oxts" / "timestamps.txt", stamps)
    return KittiRawDrive(path)
