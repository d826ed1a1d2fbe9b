"""The street's layout and motion: terrain, a centreline of straights and arcs,
and the drives of the ego car and the moving cars along it.

Map frame M: x, y on the ground, z up (metres). A place on the street is
(s, l): arc length along the centreline and lateral offset, positive to the
left. Everything placed along the road goes through `Road.to_map`, so the mesh
builder, the trajectories and the shading agree on where things are.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.data.synth.noise import lattice_noise

DS = 0.5                 # centreline sample spacing (m)
EGO_START_S = 40.0       # road behind the ego at frame 0 (m)
LOOKAHEAD = 180.0        # road beyond the ego's last position (m)
LANE_OFFSET = 1.75       # lane centre from the centreline (m); the ego drives on the right
MAX_HEADING = np.deg2rad(75.0)  # keeps the road from turning back onto itself
LATERAL_ACCEL = 2.0      # m/s^2 the ego allows in curves
ACCEL, DECEL = 1.5, 3.0  # m/s^2
# Cross-section of one side of the street, centre outwards (m): the road's edge, the kerb's
# height and the pavement's outer edge (world's road surface; props keep clear of them).
ROAD_HALF, KERB_HEIGHT, PAVEMENT_OUTER = 5.7, 0.14, 9.0


@dataclass(frozen=True)
class Terrain:
    """Uneven ground: a gentle large-scale relief plus small bumps (metres)."""

    seed: int

    def height(self, x, y) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        big = lattice_noise(x / 140.0, y / 140.0, self.seed + 11)
        mid = lattice_noise(x / 35.0, y / 35.0, self.seed + 12)
        small = lattice_noise(x / 4.0, y / 4.0, self.seed + 13)
        return 2.5 * (big - 0.5) + 0.3 * (mid - 0.5) + 0.04 * (small - 0.5)


class Road:
    """A centreline sampled every DS metres: positions (n, 2), headings and curvatures (n,)."""

    def __init__(self, xy: np.ndarray, heading: np.ndarray, curvature: np.ndarray):
        self.xy = xy
        self.heading = heading
        self.curvature = curvature
        self.s = np.arange(len(xy)) * DS

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def truncated(self, length: float) -> "Road":
        n = min(len(self.s), int(np.ceil(length / DS)) + 1)
        return Road(self.xy[:n].copy(), self.heading[:n].copy(), self.curvature[:n].copy())

    def frame(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Centreline position (n, 2) and heading (n,) at arc lengths `s` (clamped to the road)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        psi = np.interp(s, self.s, self.heading)
        return np.stack([x, y], axis=-1), psi

    def to_map(self, s, l) -> np.ndarray:
        """Map (x, y) of road coordinates (s, l); (n, 2)."""
        xy, psi = self.frame(s)
        l = np.asarray(l, dtype=np.float64)
        return xy + l[..., None] * np.stack([-np.sin(psi), np.cos(psi)], axis=-1)

    def curvature_at(self, s) -> np.ndarray:
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        return np.interp(s, self.s, self.curvature)


def make_road(rng: np.random.Generator, length: float,
              radius_m: tuple[float, float] = (30.0, 90.0)) -> Road:
    """Straights of 30..120 m and arcs of radius `radius_m` (30..90 m) turning 20..90 deg,
    from heading 0."""
    first = EGO_START_S + 20.0
    segments: list[tuple[float, float]] = [(first, 0.0)]   # (length, curvature)
    total, heading = first, 0.0
    while total < length:
        radius = rng.uniform(*radius_m)
        angle = np.deg2rad(rng.uniform(20.0, 90.0)) * rng.choice([-1.0, 1.0])
        if abs(heading + angle) > MAX_HEADING:
            angle = -angle
        if abs(heading + angle) > MAX_HEADING:
            angle = np.sign(angle) * max(0.0, MAX_HEADING - abs(heading))
        heading += angle
        arc = abs(angle) * radius
        straight = rng.uniform(30.0, 120.0)
        segments += [(arc, np.sign(angle) / radius), (straight, 0.0)]
        total += arc + straight
    n = int(np.ceil(total / DS)) + 1
    s = np.arange(n) * DS
    kappa = np.zeros(n)
    start = 0.0
    for seg_len, k in segments:
        kappa[(s >= start) & (s < start + seg_len)] = k
        start += seg_len
    # Heading integrates curvature; positions integrate the midpoint heading of each step.
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * DS)])
    mid = 0.5 * (psi[1:] + psi[:-1])
    xy = np.zeros((n, 2))
    xy[1:, 0] = np.cumsum(np.cos(mid) * DS)
    xy[1:, 1] = np.cumsum(np.sin(mid) * DS)
    return Road(xy, psi, kappa)


def ground_poses(road: Road, terrain: Terrain, s, l, yaw=0.0, reverse=False) -> np.ndarray:
    """(n, 4, 4) T_M_vehicle for vehicles at (s, l), standing on the terrain.

    The vehicle frame is x forward, y left, z up with its origin on the ground;
    pitch and roll follow the terrain under its wheels (2.8 m wheelbase, 1.6 m
    track). `yaw` adds to the road heading; `reverse` drives against it.
    """
    s = np.atleast_1d(np.asarray(s, dtype=np.float64))
    l = np.broadcast_to(np.asarray(l, dtype=np.float64), s.shape)
    yaw = np.broadcast_to(np.asarray(yaw, dtype=np.float64), s.shape)
    xy = road.to_map(s, l)
    _, psi = road.frame(s)
    psi = psi + yaw + (np.pi if reverse else 0.0)
    fwd = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    left = np.stack([-np.sin(psi), np.cos(psi)], axis=-1)
    h = terrain.height
    z = h(xy[:, 0], xy[:, 1])
    front, rear = xy + 1.4 * fwd, xy - 1.4 * fwd
    lft, rgt = xy + 0.8 * left, xy - 0.8 * left
    pitch = np.arctan2(h(front[:, 0], front[:, 1]) - h(rear[:, 0], rear[:, 1]), 2.8)
    roll = np.arctan2(h(lft[:, 0], lft[:, 1]) - h(rgt[:, 0], rgt[:, 1]), 1.6)
    T = np.tile(np.eye(4), (len(s), 1, 1))
    T[:, :3, :3] = _rz(psi) @ _ry(-pitch) @ _rx(roll)
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = xy[:, 0], xy[:, 1], z
    return T


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0] = 1
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    return R


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 1, 1] = 1
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    return R


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 2, 2] = 1
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    return R


@dataclass(frozen=True)
class Drive:
    """Where a car is at each frame: arc length s (n,), lateral offset l (n,), speed (n,),
    and yaw relative to the road (n,) from drifting within the lane."""

    s: np.ndarray
    l: np.ndarray
    speed: np.ndarray
    yaw: np.ndarray
    stop: tuple[int, int] | None = None   # [first, last) frames at zero speed


def stop_window(frames: int, enabled: bool) -> tuple[int, int] | None:
    """Frames [first, last) at which the ego stands still: a few frames near the middle."""
    if not enabled or frames < 8:
        return None
    hold = int(np.clip(frames // 12, 4, 25))
    first = min(int(round(0.45 * (frames - 1))), frames - 1 - hold)
    return max(first, 1), max(first, 1) + hold


def plan_ego(rng: np.random.Generator, road: Road, frames: int, dt: float, max_speed: float,
             stop: bool, cruise_min: float = 0.55) -> Drive:
    """The ego's drive: cruise speeds in [cruise_min, 1] x max_speed that change every
    6..15 s, slowing for curves (lateral acceleration <= 2 m/s^2), one full stop when
    `stop`, 1.5 m/s^2 up, 3 down.
    """
    window = stop_window(frames, stop)
    targets = np.empty(frames)
    i = 0
    while i < frames:
        span = int(rng.integers(int(6 / dt), int(15 / dt)))
        targets[i:i + span] = rng.uniform(cruise_min, 1.0) * max_speed
        i += span
    s = np.empty(frames)
    v = np.empty(frames)
    s[0] = EGO_START_S

    def allowed(i: int, s_now: float) -> float:
        cap = targets[i]
        ahead = s_now + np.arange(0.0, 60.0, 2.0)
        kappa = np.abs(road.curvature_at(ahead)) + 1e-9
        v_curve = np.sqrt(LATERAL_ACCEL / kappa)
        cap = min(cap, float(np.min(np.sqrt(v_curve ** 2 + 2 * DECEL * (ahead - s_now)))))
        if window is not None and i < window[0]:
            cap = min(cap, DECEL * (window[0] - i) * dt)
        return cap

    v[0] = allowed(0, s[0])
    for i in range(1, frames):
        if window is not None and window[0] <= i < window[1]:
            v_next = 0.0
        else:
            cap = allowed(i, s[i - 1])
            v_next = v[i - 1] + np.clip(cap - v[i - 1], -DECEL * dt, ACCEL * dt)
            if window is not None and i < window[0]:
                v_next = min(v_next, DECEL * (window[0] - i) * dt)
            v_next = max(v_next, 0.0)
        v[i] = v_next
        s[i] = s[i - 1] + 0.5 * (v[i - 1] + v[i]) * dt
    phase = rng.uniform(0, 2 * np.pi)
    k = 2 * np.pi / 80.0
    l = -LANE_OFFSET + 0.12 * np.sin(k * s + phase)
    yaw = np.arctan(0.12 * k * np.cos(k * s + phase))
    return Drive(s, l, v, yaw, window)


def plan_traffic(rng: np.random.Generator, ego: Drive, count: int, dt: float, max_speed: float,
                 road_length: float) -> list[tuple[Drive, bool]]:
    """`count` moving cars and whether each drives against the road direction.

    Oncoming cars (left lane) meet the ego at a random time of the sequence;
    cars in the ego's lane start ahead of it and are faster than the ego can be,
    so nobody collides.
    """
    frames = len(ego.s)
    t = np.arange(frames) * dt
    cars = []
    for _ in range(count):
        oncoming = rng.random() < 0.65
        if oncoming:
            speed = rng.uniform(5.0, 12.0)
            k_meet = int(rng.integers(0, frames))
            s = ego.s[k_meet] + speed * (t[k_meet] - t)
            l = np.full(frames, LANE_OFFSET)
        else:
            speed = max_speed + rng.uniform(1.0, 4.0)
            s = ego.s[0] + rng.uniform(12.0, 80.0) + speed * t
            l = np.full(frames, -LANE_OFFSET)
        s = np.where((s > 5.0) & (s < road_length - 5.0), s, np.nan)
        cars.append((Drive(s, l, np.full(frames, speed), np.zeros(frames)), oncoming))
    return cars


def plan_pace_cars(rng: np.random.Generator, ego: Drive, count: int, dt: float,
                   beside_l: float) -> list[Drive]:
    """`count` cars keeping pace with the ego (stop-and-go traffic): alternately in its
    lane 8, 17, 26 .. m ahead and in the lane beside it (`beside_l`) -4, 5, 14 .. m
    ahead, each surging back and forth along the road by up to 1.5 m over 3-9 s, so
    they move in the world while standing almost still in the image. Spaced 9 m apart
    in a lane, they never touch each other or the ego.
    """
    frames = len(ego.s)
    t = np.arange(frames) * dt
    cars = []
    for k in range(count):
        j, beside = divmod(k, 2)
        gap = (-4.0 if beside else 8.0) + 9.0 * j + float(rng.uniform(0.0, 2.0))
        amp = float(rng.uniform(0.5, 1.5))
        period = float(rng.uniform(3.0, 9.0))
        phase = float(rng.uniform(0.0, 2 * np.pi))
        s = ego.s + gap + amp * np.sin(2 * np.pi * t / period + phase)
        speed = np.gradient(s, dt) if frames > 1 else np.zeros(frames)
        l = np.full(frames, beside_l if beside else ego.l.mean())
        cars.append(Drive(s, l, speed, np.zeros(frames)))
    return cars
