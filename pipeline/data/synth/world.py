"""The procedural driving world: one street, deterministic from the config's seed.

`build_world(cfg)` lays out a road (lanes, markings, parking strips, kerbs,
pavements) over uneven ground, lines it with buildings at varied set-backs and
heights, street lights, trees, signs, fences, hedges, bins and other clutter,
parks cars along it, and plans the drives of the ego car and of the moving
cars. Each part draws from its own random stream, so the layout is a pure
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
from pipeline.data.synth.materials import facade_layout
from pipeline.data.synth.meshes import MeshArrays, MeshBuilder, pose
from pipeline.data.synth.road import (EGO_START_S, LOOKAHEAD, Drive, Road, Terrain, ground_poses,
                                      make_road, plan_ego, plan_pace_cars, plan_traffic)
from pipeline.data.synth.sensors import T_vehicle_cam0, rig_calibration

# Cross-section of one side of the street, centre outwards: (l, height above terrain).
ROAD_HALF, KERB_HEIGHT, PAVEMENT_OUTER = 5.7, 0.14, 9.0
_PROFILE = [(0.0, 0.0), (0.9, 0.0), (1.75, 0.0), (2.6, 0.0), (3.5, 0.0), (4.05, 0.0), (4.6, 0.0),
            (5.15, 0.0), (ROAD_HALF, 0.0), (ROAD_HALF, KERB_HEIGHT), (5.9, KERB_HEIGHT),
            (6.7, KERB_HEIGHT), (7.45, KERB_HEIGHT), (8.2, KERB_HEIGHT),
            (PAVEMENT_OUTER, KERB_HEIGHT), (PAVEMENT_OUTER, -0.5)]
_PROFILE_MAT = [mt.ASPHALT] * 8 + [mt.KERB, mt.KERB] + [mt.PAVEMENT] * 4 + [mt.CONCRETE]
GROUND_REACH = 120.0     # ground extends this far from the centreline (m)
GROUND_STEP = 2.0        # ground grid spacing (m)
SINK_REACH = 6.5         # ground nodes nearer the centreline sink below the road (m)
PARKING_L = 4.6          # parked cars' lateral offset (m)
BUILDING_CELL = 4.0      # walls are split into tiles this big: tighter boxes for the ray tracer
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


class _Clearance:
    """Distance from map points to the nearest point of the centreline."""

    def __init__(self, road: Road):
        import open3d as o3d

        self._o3c = o3d.core
        self._nns = o3d.core.nns.NearestNeighborSearch(
            o3d.core.Tensor(road.xy.astype(np.float32)))
        self._nns.knn_index()

    def distance(self, xy: np.ndarray) -> np.ndarray:
        if len(xy) == 0:
            return np.zeros(0)
        _, d2 = self._nns.knn_search(self._o3c.Tensor(np.ascontiguousarray(xy, np.float32)), 1)
        return np.sqrt(d2.numpy()[:, 0].astype(np.float64))


def _footprint(T: np.ndarray, lx: float, ly: float, step: float = 1.0) -> np.ndarray:
    """Map (x, y) points along the outline of a lx x ly footprint centred in frame T."""
    nx, ny = max(2, int(np.ceil(lx / step)) + 1), max(2, int(np.ceil(ly / step)) + 1)
    xs, ys = np.linspace(-lx / 2, lx / 2, nx), np.linspace(-ly / 2, ly / 2, ny)
    pts = np.concatenate([np.column_stack([xs, np.full(nx, -ly / 2)]),
                          np.column_stack([xs, np.full(nx, ly / 2)]),
                          np.column_stack([np.full(ny, -lx / 2), ys]),
                          np.column_stack([np.full(ny, lx / 2), ys])])
    return pts @ T[:2, :2].T + T[:2, 3]


class _Street:
    """Places objects in road coordinates (s, l) and checks their clearance."""

    def __init__(self, road: Road, terrain: Terrain, builder: MeshBuilder, ids: _Ids):
        self.road, self.terrain, self.b, self.ids = road, terrain, builder, ids
        self.clear = _Clearance(road)

    def frame(self, s: float, l: float, yaw: float = 0.0, sink: float = 0.0) -> np.ndarray:
        xy = self.road.to_map(np.array([s]), np.array([l]))[0]
        _, psi = self.road.frame(np.array([s]))
        z = float(self.terrain.height(xy[0], xy[1])) - sink
        return pose(xy[0], xy[1], z, float(psi[0]) + yaw)

    def fits(self, T: np.ndarray, lx: float, ly: float, lo: float, hi: float = np.inf) -> bool:
        d = self.clear.distance(_footprint(T, lx, ly))
        return bool(d.min() >= lo and d.max() <= hi)

    def base(self, T: np.ndarray, lx: float, ly: float) -> tuple[float, float]:
        """(lowest terrain under the footprint, terrain at its centre)."""
        pts = _footprint(T, lx, ly, step=max(lx, ly) / 2)
        h = self.terrain.height(pts[:, 0], pts[:, 1])
        centre = float(self.terrain.height(T[0, 3], T[1, 3]))
        return float(h.min()), centre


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
    street = _Street(road, terrain, b, ids)
    _road_surface(b, road, terrain)
    _ground(b, road, terrain, street.clear)
    _buildings(street, _rng(cfg, "buildings"), cfg)
    _furniture(street, _rng(cfg, "furniture"), cfg, stop_lines)
    _parked_cars(street, _rng(cfg, "parked"), cfg, keep_clear)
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


def _ground(b: MeshBuilder, road: Road, terrain: Terrain, clear: _Clearance) -> None:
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


def _buildings(st: _Street, rng: np.random.Generator, cfg: SynthConfig) -> None:
    """Terraces of buildings on both sides, with alleys, open lots and a few blank warehouses,
    `building_setback_m` farther from the pavement than a street's."""
    back = cfg.world.building_setback_m
    for side in (1.0, -1.0):
        s = float(rng.uniform(0.0, 8.0))
        while s < st.road.length:
            r = rng.random()
            if r < 0.12:
                lot = float(rng.uniform(10.0, 25.0))
                _open_lot(st, rng, s, lot, side, back)
                s += lot
                continue
            obj = st.ids()
            bay, floor = (float(x) for x in facade_layout(obj))
            if r < 0.19:
                material = mt.PLAIN
                width = float(rng.uniform(30.0, 60.0))
                depth = float(rng.uniform(15.0, 25.0))
                height = float(rng.uniform(5.0, 9.0))
            else:
                low = rng.random() < cfg.world.low_texture
                material = mt.PLAIN if low else (mt.BRICK if rng.random() < 0.4 else mt.PLASTER)
                width = bay * int(rng.integers(3, 9))
                depth = bay * int(rng.integers(3, 6))
                height = floor * int(rng.integers(2, 7)) + 0.6
            setback = PAVEMENT_OUTER + 0.5 + float(rng.choice([0.0, 0.0, 0.0, 0.5, 2.0, 4.0])) + back
            T = st.frame(s + width / 2, side * (setback + depth / 2))
            if st.fits(T, width, depth, PAVEMENT_OUTER + 0.3):
                z_min, z_mid = st.base(T, width, depth)
                T[2, 3] = z_min - 0.4
                sunk = z_mid - T[2, 3]
                st.b.box(T, (width, depth, height + sunk), material, obj, top=mt.ROOF, v0=-sunk,
                         cell=BUILDING_CELL)
                gap = float(rng.choice([0.0, 0.0, 0.0, 0.0, 1.5, 3.0, 6.0]))
                if gap >= 3.0:
                    _fence(st, rng, s + width, gap, side, back)
                s += width + gap
            else:
                s += 5.0


def _fence(st: _Street, rng: np.random.Generator, s0: float, length: float, side: float,
           back: float = 0.0) -> None:
    """A run of fence panels with posts, a hedge or a low wall along the front line."""
    l = side * (PAVEMENT_OUTER + 0.6 + back)
    kind = rng.random()
    obj = st.ids()
    if kind < 0.3:
        T = st.frame(s0 + length / 2, l, sink=0.3)
        if st.fits(T, length, 0.9, PAVEMENT_OUTER + 0.05):
            st.b.box(T, (length, 0.9, 1.3), mt.FOLIAGE, obj, top=mt.FOLIAGE, v0=-0.3)
        return
    material, height = (mt.WOOD, float(rng.uniform(1.2, 2.0))) if kind < 0.75 else (mt.CONCRETE, 1.0)
    n = max(1, int(round(length / 2.5)))
    panel = length / n
    for i in range(n):
        T = st.frame(s0 + (i + 0.5) * panel, l, sink=0.2)
        if not st.fits(T, panel, 0.06, PAVEMENT_OUTER + 0.05):
            continue
        st.b.box(T, (panel - 0.1, 0.06, height + 0.2), material, obj, top=material, v0=-0.2)
        P = st.frame(s0 + i * panel + 0.05, l, sink=0.2)
        st.b.box(P, (0.1, 0.1, height + 0.35), mt.METAL, obj, top=mt.METAL, v0=-0.2)


def _open_lot(st: _Street, rng: np.random.Generator, s0: float, length: float, side: float,
              back: float = 0.0) -> None:
    """A gap in the terrace: a fence or hedge, trees behind it, maybe a shipping container."""
    _fence(st, rng, s0, length, side, back)
    for s in np.arange(s0 + 3.0, s0 + length - 2.0, float(rng.uniform(5.0, 8.0))):
        l = side * (float(rng.uniform(12.0, 16.0)) + back)
        _tree(st, rng, float(s), l, PAVEMENT_OUTER + 2.5)
    if rng.random() < 0.5 and length > 12.0:
        obj = st.ids()
        T = st.frame(s0 + length / 2, side * (19.0 + back), yaw=float(rng.uniform(-0.3, 0.3)),
                     sink=0.2)
        size = (float(rng.choice([6.1, 12.2])), 2.44, 2.6)
        if st.fits(T, size[0], size[1], PAVEMENT_OUTER + 1.0):
            st.b.box(T, size, mt.CLUTTER, obj, top=mt.CLUTTER, v0=-0.2)


def _tree(st: _Street, rng: np.random.Generator, s: float, l: float, clearance: float) -> None:
    T = st.frame(s, l, sink=0.2)
    if not st.fits(T, 0.6, 0.6, clearance):
        return
    obj = st.ids()
    trunk_r = float(rng.uniform(0.12, 0.2))
    trunk_h = float(rng.uniform(2.3, 3.3))
    crown = float(rng.uniform(1.4, 2.4))
    st.b.cylinder(T, trunk_r, trunk_h + 0.2 + crown * 0.5, mt.BARK, obj, segments=8, caps=False)
    C = T.copy()
    C[2, 3] += 0.2 + trunk_h + crown * 0.8
    st.b.blob(C, crown, mt.FOLIAGE, obj, seed=int(rng.integers(0, 2**31)))


def _furniture(st: _Street, rng: np.random.Generator, cfg: SynthConfig,
               stop_lines: list[float]) -> None:
    """Street lights, trees, signs, bins, bollards, benches and cabinets on the pavements
    (none without `furniture`)."""
    if not cfg.world.furniture:
        return
    length = st.road.length
    pave = ROAD_HALF + 0.3
    for side in (1.0, -1.0):
        lamps = np.arange(float(rng.uniform(0, 30)), length, float(rng.uniform(28.0, 36.0)))
        for s in lamps:
            _lamp(st, float(s), side * 8.6, side)
        s = float(rng.uniform(0.0, 10.0))
        while s < length:
            if np.min(np.abs(lamps - s)) > 2.5 and rng.random() < cfg.world.trees:
                _tree(st, rng, s, side * 7.7, pave)
            s += float(rng.uniform(9.0, 14.0))
        s = float(rng.uniform(0.0, 15.0))
        while s < length:
            kind = rng.random()
            if np.min(np.abs(lamps - s)) > 1.5:
                _small_object(st, rng, s, side, kind)
            s += float(rng.uniform(8.0, 25.0))
    for s in stop_lines:
        obj = st.ids()
        T = st.frame(s + 0.5, -(ROAD_HALF + 0.6))
        st.b.cylinder(T, 0.07, 3.6, mt.METAL, obj, segments=8)
        H = T.copy()
        H[2, 3] += 3.6
        st.b.box(H, (0.3, 0.35, 1.0), mt.CLUTTER, obj, top=mt.CLUTTER)


def _lamp(st: _Street, s: float, l: float, side: float) -> None:
    T = st.frame(s, l, sink=0.2)
    if not st.fits(T, 0.3, 0.3, ROAD_HALF + 0.3):
        return
    obj = st.ids()
    height = 7.5
    st.b.cylinder(T, 0.09, height + 0.2, mt.METAL, obj, segments=8)
    toward_road = st.frame(s, l, yaw=-side * np.pi / 2, sink=0.2)
    arm = toward_road @ pose(0.9, 0.0, height)
    st.b.box(arm, (1.8, 0.1, 0.1), mt.METAL, obj, top=mt.METAL, bottom=True)
    head = toward_road @ pose(1.8, 0.0, height - 0.12)
    st.b.box(head, (0.6, 0.3, 0.15), mt.LAMP, obj, top=mt.METAL, bottom=True)


def _small_object(st: _Street, rng: np.random.Generator, s: float, side: float, kind: float) -> None:
    obj = st.ids()
    if kind < 0.25:      # a sign on a post, facing the traffic
        T = st.frame(s, side * 6.3, sink=0.2)
        if st.fits(T, 0.1, 0.1, ROAD_HALF + 0.3):
            st.b.cylinder(T, 0.04, 2.4, mt.METAL, obj, segments=6)
            P = T @ pose(0.0, 0.0, 2.0)
            st.b.box(P, (0.04, 0.6, 0.6), mt.SIGN, obj, top=mt.METAL)
    elif kind < 0.45:    # a row of bollards along the kerb
        for i in range(int(rng.integers(3, 7))):
            T = st.frame(s + 1.5 * i, side * 6.15, sink=0.2)
            if st.fits(T, 0.2, 0.2, ROAD_HALF + 0.2):
                st.b.cylinder(T, 0.08, 1.1, mt.METAL, obj, segments=8)
    elif kind < 0.65:    # a wheelie bin
        T = st.frame(s, side * 8.5, sink=0.2)
        if st.fits(T, 0.7, 0.7, ROAD_HALF + 0.3):
            st.b.cylinder(T, 0.3, 1.2, mt.CLUTTER, obj, segments=10)
    elif kind < 0.8:     # a bench
        T = st.frame(s, side * 8.6, sink=0.2)
        if st.fits(T, 1.6, 0.5, ROAD_HALF + 0.3):
            st.b.box(T, (1.6, 0.5, 0.65), mt.WOOD, obj, top=mt.WOOD, v0=-0.2)
    else:                # a street cabinet
        T = st.frame(s, side * 8.6, sink=0.2)
        if st.fits(T, 0.8, 0.4, ROAD_HALF + 0.3):
            st.b.box(T, (0.8, 0.4, 1.5), mt.CLUTTER, obj, top=mt.CLUTTER, v0=-0.2)


def _parked_cars(st: _Street, rng: np.random.Generator, cfg: SynthConfig,
                 keep_clear: list[tuple[float, float]]) -> None:
    """Cars in the parking strips, nose to tail, facing the traffic of their side."""
    for side in (1.0, -1.0):
        s = float(rng.uniform(2.0, 8.0))
        while s < st.road.length - 3.0:
            slot = float(rng.uniform(5.6, 6.6))
            clear = all(not (a <= s <= b) for a, b in keep_clear)
            if clear and rng.random() < cfg.world.parked_cars:
                obj = st.ids()
                l = side * (PARKING_L + float(rng.uniform(-0.15, 0.15)))
                T = ground_poses(st.road, st.terrain, np.array([s]), np.array([l]),
                                 yaw=float(rng.uniform(-0.04, 0.04)), reverse=side > 0)[0]
                mesh = car_mesh(rng, obj)
                st.b.add(mesh.transformed(T), mesh.triangles, mesh.uv, mesh.material, obj)
            s += slot


def car_mesh(rng: np.random.Generator, obj: int) -> MeshArrays:
    """A car (or a van) in its own frame: x forward, y left, z up, origin on the ground."""
    b = MeshBuilder()
    length = float(rng.uniform(3.9, 4.8))
    width = float(rng.uniform(1.7, 1.9))
    van = rng.random() < 0.15
    clearance = 0.28
    body = float(rng.uniform(0.62, 0.78)) + (0.35 if van else 0.0)
    b.box(pose(0, 0, clearance), (length, width, body), mt.CAR_PAINT, obj, top=mt.CAR_PAINT,
          bottom=True, v0=clearance)
    cab_len = length * (0.72 if van else 0.5)
    cab_h = 0.7 if van else float(rng.uniform(0.4, 0.52))
    b.box(pose(-0.12 * length, 0, clearance + body), (cab_len, width * 0.9, cab_h), mt.CAR_GLASS,
          obj, top=mt.CAR_PAINT, v0=clearance + body)
    r = 0.33
    axle = 0.5 * length - 0.85
    for x in (axle, -axle):
        for side in (1.0, -1.0):
            T = pose(x, side * (width / 2 - 0.2), r)
            # Turn the cylinder's z axis to point sideways (outwards).
            R = np.eye(4)
            R[:3, :3] = [[1, 0, 0], [0, 0, side], [0, -side, 0]]
            b.cylinder(T @ R, r, 0.25, mt.TYRE, obj, segments=12, cap_material=mt.RIM)
    return b.build()


def ego_heights(world: World) -> np.ndarray:
    """(N,) cam0 height above the terrain straight below it, per frame (for checks)."""
    p = world.T_M_cam0[:, :3, 3]
    return p[:, 2] - world.terrain.height(p[:, 0], p[:, 1])


__all__ = ["World", "MovingCar", "build_world", "car_mesh", "ego_heights"]
