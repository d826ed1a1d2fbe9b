"""The procedural driving world: one street, deterministic from the config's seed.

`build_world(cfg)` lays out a road (lanes, markings, parking strips, kerbs,
pavements) over uneven ground, lines it with the props of pipeline/data/synth/props.py
(buildings at varied set-backs and heights, street lights, trees, signs, fences,
hedges, bins and other clutter, parked cars), and plans the drives of the ego car and
of the moving cars. Each part draws from its own random stream, so the layout is a pure
function of the seed and the options.

Frames: the world is built in a map frame M (z up); `World` hands out the
static surfaces and the moving cars in the sequence's world frame W, which
is cam0 of frame 0 (KITTI's convention), via `T_W_M`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from afmap_core.calibration import Calibration
from configs.synth import SynthConfig
from pipeline.data.synth import materials as mt
from pipeline.data.synth.meshes import MeshArrays, MeshBuilder
from pipeline.data.synth.props import (PARKING_L, Clearance, Street, buildings, car_mesh, furniture,
                                       parked_cars)
from pipeline.data.synth.road import (EGO_START_S, KERB_HEIGHT, LOOKAHEAD, PAVEMENT_OUTER,
                                      ROAD_HALF, Drive, Road, Terrain, ground_poses, make_road,
                                      plan_ego, plan_pace_cars, plan_traffic)
from pipeline.data.synth.sensors import T_vehicle_cam0, rig_calibration

# Cross-section of one side of the street, centre outwards: (l, height above terrain).
_PROFILE = [(0.0, 0.0), (0.9, 0.0), (1.75, 0.0), (2.6, 0.0), (3.5, 0.0), (4.05, 0.0), (4.6, 0.0),
            (5.15, 0.0), (ROAD_HALF, 0.0), (ROAD_HALF, KERB_HEIGHT), (5.9, KERB_HEIGHT),
            (6.7, KERB_HEIGHT), (7.45, KERB_HEIGHT), (8.2, KERB_HEIGHT),
            (PAVEMENT_OUTER, KERB_HEIGHT), (PAVEMENT_OUTER, -0.5)]
_PROFILE_MAT = [mt.ASPHALT] * 8 + [mt.KERB, mt.KERB] + [mt.PAVEMENT] * 4 + [mt.CONCRETE]
GROUND_REACH = 120.0     # ground extends this far from the centreline (m)
GROUND_STEP = 2.0        # ground grid spacing (m)
SINK_REACH = 6.5         # ground nodes nearer the centreline sink below the road (m)
ROAD_OBJ, GROUND_OBJ = 0, 1
_STREAMS = {"road": 1, "ego": 2, "traffic": 3, "buildings": 4, "furniture": 5, "parked": 6,
            "light": 7, "exposure": 8, "cars": 9, "pace": 10}


@dataclass
class MovingCar:
    """A car driving along the road: its mesh in its own frame (x forward, y left,
    z up, origin on the ground) and its pose per frame (NaN where it is off the road)."""

    obj: int
    mesh: MeshArrays
    T_M_car: np.ndarray      # (N, 4, 4)
    visible: np.ndarray      # (N,) bool


@dataclass
class World:
    """Everything the renderer and the other stages need to know about a synthetic sequence.

    static: the static surfaces in the map frame M. T_M_cam0: (N, 4, 4) cam0 per
    frame. T_W_M: (4, 4) map to the sequence's world frame (cam0 of frame 0).
    """

    config: SynthConfig
    road: Road
    terrain: Terrain
    static: MeshArrays
    cars: list[MovingCar]
    ego: Drive
    T_M_cam0: np.ndarray
    T_W_M: np.ndarray
    sun: np.ndarray
    exposure: np.ndarray
    calibration: Calibration
    crossings: list[tuple[float, float]] = field(default_factory=list)
    stop_lines: list[float] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return len(self.T_M_cam0)

    @property
    def times(self) -> np.ndarray:
        """(N,) float64 seconds."""
        return np.arange(self.frames) / self.config.fps

    def poses(self) -> np.ndarray:
        """(N, 4, 4) float64 ground-truth `T_w_cam0` (cam0 of frame 0 is the world)."""
        poses = self.T_W_M[None] @ self.T_M_cam0
        poses[0] = np.eye(4)      # exactly, not up to round-off
        return poses

    def static_mesh(self):
        """The true static surfaces as an `open3d.t.geometry.TriangleMesh` in the world frame.

        Float32 positions (metres, world = cam0 of frame 0) and int32 triangles,
        with triangle attributes `material` (uint8) and `object` (int32). It is
        the exact geometry the cameras and the LiDAR see, less the moving cars.
        """
        return _o3d_mesh(self.static.transformed(self.T_W_M), self.static)

    def dynamic_poses(self, frame: int) -> dict[int, np.ndarray]:
        """Object id -> (4, 4) `T_w_car` of each moving car on the road at `frame`."""
        return {c.obj: self.T_W_M @ c.T_M_car[frame] for c in self.cars if c.visible[frame]}

    def dynamic_trajectories(self) -> dict[int, np.ndarray]:
        """Object id -> (N, 4, 4) `T_w_car` per frame of each moving car; NaN where it is
        off the road (not in the scene)."""
        return {c.obj: self.T_W_M[None] @ c.T_M_car for c in self.cars}

    def dynamic_mesh(self, frame: int):
        """The moving cars at `frame` as one `open3d.t.geometry.TriangleMesh` (world frame)."""
        parts = [(c.mesh, self.T_W_M @ c.T_M_car[frame]) for c in self.cars if c.visible[frame]]
        if not parts:
            return _o3d_mesh(np.zeros((0, 3)), MeshArrays.empty())
        b = MeshBuilder()
        for mesh, T in parts:
            b.add(mesh.transformed(T), mesh.triangles, mesh.uv, mesh.material, int(mesh.obj[0]))
        m = b.build()
        return _o3d_mesh(m.vertices, m)


def _o3d_mesh(vertices: np.ndarray, arrays: MeshArrays):
    import open3d as o3d

    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(arrays.triangles, dtype=np.int32))
    mesh.triangle.material = o3d.core.Tensor(np.ascontiguousarray(arrays.material))
    mesh.triangle.object = o3d.core.Tensor(np.ascontiguousarray(arrays.obj))
    return mesh


def _rng(cfg: SynthConfig, stream: str) -> np.random.Generator:
    return np.random.default_rng([cfg.seed, _STREAMS[stream]])


class _Ids:
    def __init__(self, start: int):
        self.next = start

    def __call__(self) -> int:
        self.next += 1
        return self.next - 1


def build_world(cfg: SynthConfig) -> World:
    """The world of `cfg`: static surfaces, moving cars, the ego's drive, light and exposure."""
    dt = 1.0 / cfg.fps
    bound = EGO_START_S + cfg.frames * dt * cfg.world.max_speed + LOOKAHEAD + 10.0
    road = make_road(_rng(cfg, "road"), bound, cfg.world.curve_radius_m)
    ego = plan_ego(_rng(cfg, "ego"), road, cfg.frames, dt, cfg.world.max_speed, cfg.world.stop,
                   cfg.world.cruise_min)
    road = road.truncated(float(ego.s[-1]) + LOOKAHEAD)
    terrain = Terrain(cfg.seed)
    T_M_V = ground_poses(road, terrain, ego.s, ego.l, yaw=ego.yaw)
    T_M_cam0 = T_M_V @ T_vehicle_cam0()
    T_W_M = np.linalg.inv(T_M_cam0[0])

    crossings, stop_lines, keep_clear = [], [], []
    if ego.stop is not None:
        s_stop = float(ego.s[ego.stop[0]])
        stop_lines.append(s_stop + 2.5)
        crossings.append((s_stop + 4.0, s_stop + 7.0))
        keep_clear.append((s_stop - 3.0, s_stop + 10.0))

    b = MeshBuilder()
    ids = _Ids(2)
    street = Street(road, terrain, b, ids)
    _road_surface(b, road, terrain)
    _ground(b, road, terrain, street.clear)
    buildings(street, _rng(cfg, "buildings"), cfg)
    furniture(street, _rng(cfg, "furniture"), cfg, stop_lines)
    parked_cars(street, _rng(cfg, "parked"), cfg, keep_clear)
    static = b.build()

    cars = []
    rng_cars = _rng(cfg, "cars")
    drives = plan_traffic(_rng(cfg, "traffic"), ego, cfg.moving_cars, dt, cfg.world.max_speed,
                          road.length)
    if cfg.world.pace_cars:
        drives += [(d, False) for d in plan_pace_cars(_rng(cfg, "pace"), ego,
                                                      cfg.world.pace_cars, dt, -PARKING_L)]
    for drive, oncoming in drives:
        obj = ids()
        visible = np.isfinite(drive.s)
        T = np.full((cfg.frames, 4, 4), np.nan)
        if visible.any():
            T[visible] = ground_poses(road, terrain, drive.s[visible], drive.l[visible],
                                      reverse=oncoming)
        cars.append(MovingCar(obj, car_mesh(rng_cars, obj), T, visible))

    rng = _rng(cfg, "light")
    az, el = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(30.0, 60.0))
    sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    exposure = _exposure(_rng(cfg, "exposure"), cfg)
    return World(cfg, road, terrain, static, cars, ego, T_M_cam0, T_W_M, sun, exposure,
                 rig_calibration(cfg.width, cfg.height), crossings, stop_lines)


def _exposure(rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """(N,) exposure gains: a slow drift plus a small flicker, within +-exposure_jitter."""
    t = np.arange(cfg.frames) / cfg.fps
    slow = sum(np.sin(2 * np.pi * t / rng.uniform(4.0, 20.0) + rng.uniform(0, 2 * np.pi))
               for _ in range(2)) / 2
    fast = np.clip(rng.normal(0.0, 0.5, cfg.frames), -1, 1)
    return 1.0 + cfg.exposure_jitter * np.clip(0.7 * slow + 0.3 * fast, -1, 1)


# ---------------------------------------------------------------------- static parts
def _road_surface(b: MeshBuilder, road: Road, terrain: Terrain) -> None:
    """Lanes, parking strips, kerbs and pavements swept along the centreline; uv = (s, v)
    with v the signed distance across the surface from the centreline."""
    one = np.array(_PROFILE)
    prof = np.concatenate([one[:0:-1] * [-1, 1], one])
    mats = np.array(_PROFILE_MAT[::-1] + _PROFILE_MAT, dtype=np.uint8)
    seg = np.linalg.norm(np.diff(prof, axis=0), axis=1)
    v = np.concatenate([[0.0], np.cumsum(seg)])
    v -= v[len(one) - 1]
    s = np.arange(0.0, road.length + 1e-9, 1.0)
    S, L = np.meshgrid(s, prof[:, 0], indexing="ij")
    xy = road.to_map(S.ravel(), L.ravel())
    z = terrain.height(xy[:, 0], xy[:, 1]) + np.tile(prof[:, 1], len(s))
    verts = np.column_stack([xy, z])
    uv = np.column_stack([S.ravel(), np.tile(v, len(s))])
    P = len(prof)
    j, k = np.meshgrid(np.arange(len(s) - 1), np.arange(P - 1), indexing="ij")
    a = (j * P + k).ravel()
    bb, c, d = a + P, a + P + 1, a + 1
    tris = np.concatenate([np.column_stack([a, bb, c]), np.column_stack([a, c, d])])
    mat = np.tile(mats, len(s) - 1)
    b.add(verts, tris, uv, np.concatenate([mat, mat]), ROAD_OBJ)


def _ground(b: MeshBuilder, road: Road, terrain: Terrain, clear: Clearance) -> None:
    """A terrain grid within GROUND_REACH of the road, sunk below the road corridor."""
    lo = np.floor((road.xy.min(axis=0) - GROUND_REACH) / GROUND_STEP) * GROUND_STEP
    hi = road.xy.max(axis=0) + GROUND_REACH
    xs = np.arange(lo[0], hi[0] + GROUND_STEP, GROUND_STEP)
    ys = np.arange(lo[1], hi[1] + GROUND_STEP, GROUND_STEP)
    X, Y = np.meshgrid(xs, ys)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    dist = clear.distance(pts)
    keep = (dist < GROUND_REACH).reshape(X.shape)
    cell = keep[:-1, :-1] & keep[:-1, 1:] & keep[1:, :-1] & keep[1:, 1:]
    ny, nx = X.shape
    i, j = np.nonzero(cell)
    p00 = i * nx + j
    p01, p11, p10 = p00 + 1, p00 + nx + 1, p00 + nx
    tris = np.concatenate([np.column_stack([p00, p01, p11]), np.column_stack([p00, p11, p10])])
    # Nodes under the carriageway sink below it; triangles entirely under it are dropped
    # (never seen, and they would slow every ray that hits the road). Ground triangles
    # with a vertex beyond SINK_REACH stay below the kerb and pavement.
    sunk = dist < SINK_REACH
    tris = tris[~sunk[tris].all(axis=1)]
    used = np.unique(tris)
    remap = np.full(nx * ny, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    z = terrain.height(pts[used, 0], pts[used, 1]) - 0.6 * sunk[used]
    b.add(np.column_stack([pts[used], z]), remap[tris], pts[used], mt.GROUND, GROUND_OBJ)


def ego_heights(world: World) -> np.ndarray:
    """(N,) cam0 height above the terrain straight below it, per frame (for checks)."""
    p = world.T_M_cam0[:, :3, 3]
    return p[:, 2] - world.terrain.height(p[:, 0], p[:, 1])


__all__ = ["World", "MovingCar", "build_world", "ego_heights"]
