"""Materials: procedural albedo from surface coordinates, LiDAR reflectivity, sky, light.

A surface point is shaded from its material id, its surface coordinates (u, v)
in metres in its object's own frame (see `meshes`), its object id (for
per-object colours and layouts) and the pixel footprint `fp` in metres (for
band-limiting, see `noise`). Colours are linear RGB in [0, 1].

The textures are made to give cameras what real streets give them: corners and
blobs for ORB (windows, slabs, bricks, leaves, markings), stereo-matchable
grain on the road and walls, and a few blank, nearly uniform walls
(`PLAIN`) where multi-view matching has nothing to hold on to.
"""
from __future__ import annotations

import numpy as np

from pipeline.data.synth.noise import NoiseBank, box_mask, joints, line, rand01

_F = np.float32

# Material ids (uint8 per triangle). 0 is never used, so a zero means "unset".
ASPHALT, KERB, PAVEMENT, GROUND, BRICK, PLASTER, PLAIN, ROOF = 1, 2, 3, 4, 5, 6, 7, 8
CAR_PAINT, CAR_GLASS, TYRE, RIM, METAL, BARK, FOLIAGE, WOOD = 9, 10, 11, 12, 13, 14, 15, 16
CONCRETE, CLUTTER, SIGN, LAMP = 17, 18, 19, 20
N_MATERIALS = 21

_BRICK = np.array([(0.42, 0.17, 0.11), (0.52, 0.26, 0.16), (0.58, 0.43, 0.28), (0.36, 0.19, 0.14),
                   (0.62, 0.52, 0.40)], _F)
_PLASTER = np.array([(0.82, 0.77, 0.67), (0.72, 0.67, 0.59), (0.78, 0.62, 0.47), (0.58, 0.63, 0.68),
                     (0.82, 0.72, 0.52), (0.67, 0.72, 0.62), (0.86, 0.84, 0.81)], _F)
_PLAIN = np.array([(0.60, 0.58, 0.54), (0.68, 0.66, 0.60), (0.50, 0.52, 0.55), (0.72, 0.70, 0.64)], _F)
_CAR = np.array([(0.78, 0.78, 0.80), (0.07, 0.07, 0.08), (0.50, 0.04, 0.04), (0.08, 0.17, 0.42),
                 (0.45, 0.45, 0.47), (0.88, 0.88, 0.86), (0.17, 0.27, 0.17), (0.58, 0.42, 0.08)], _F)
_CLUTTER = np.array([(0.10, 0.35, 0.12), (0.10, 0.20, 0.55), (0.85, 0.40, 0.05), (0.80, 0.70, 0.10),
                     (0.40, 0.40, 0.40), (0.60, 0.10, 0.10)], _F)
_SIGN = np.array([(0.05, 0.2, 0.6), (0.7, 0.05, 0.05), (0.9, 0.7, 0.0)], _F)

# LiDAR reflectivity gain per material (retro-reflective signs high, glass low).
REFLECTIVITY = np.ones(N_MATERIALS, _F)
REFLECTIVITY[[CAR_GLASS, TYRE]] = 0.3
REFLECTIVITY[SIGN] = 2.5
REFLECTIVITY[FOLIAGE] = 0.8

SUN_COLOUR = np.array([1.0, 0.96, 0.88], _F)
AMBIENT = np.array([0.40, 0.44, 0.52], _F)
SKY_HORIZON = np.array([0.80, 0.85, 0.90], _F)
SKY_ZENITH = np.array([0.38, 0.52, 0.80], _F)


def facade_layout(obj) -> tuple[np.ndarray, np.ndarray]:
    """(bay width, floor height) in metres of a building's facades, from its object id.

    The world builder sizes buildings in whole bays and floors with the same
    numbers, so every facade shows whole windows.
    """
    return (_F(2.6) + _F(1.4) * rand01(obj, 11, 0), _F(2.9) + _F(0.7) * rand01(obj, 12, 0))


def _palette_index(palette: np.ndarray, obj, salt: int) -> np.ndarray:
    return (rand01(obj, salt, 0) * len(palette)).astype(np.int64) % len(palette)


def _floor_mod(x, p):
    return x - p * np.floor(x / p)


def _mix(a: np.ndarray, b, t: np.ndarray) -> np.ndarray:
    return a + (b - a) * t[:, None]


class Shader:
    """Albedo of every material; `crossings` are (s0, s1) ranges of zebra crossings and
    `stop_lines` arc lengths of stop lines on the road (from the world builder)."""

    def __init__(self, seed: int, n_objects: int, crossings=(), stop_lines=()):
        self.noise = NoiseBank(seed)
        # Per-object values (colours, facade layouts) as tables indexed by object id:
        # the same numbers as hashing the id per pixel, without the per-pixel hashing.
        ids = np.arange(max(n_objects, 1))
        self._colour = {salt: pal[_palette_index(pal, ids, salt)]
                        for salt, pal in ((1, _BRICK), (2, _PLASTER), (3, _PLAIN), (4, _CAR),
                                          (5, _CLUTTER), (6, _SIGN))}
        self._rand = {salt: rand01(ids, salt, 0) for salt in (13, 14, 15)}
        self._bay, self._floor = facade_layout(ids)
        self.crossings = [tuple(map(float, c)) for c in crossings]
        self.stop_lines = [float(s) for s in stop_lines]
        self._fns = {
            ASPHALT: self._asphalt, KERB: self._kerb, PAVEMENT: self._pavement,
            GROUND: self._ground, BRICK: self._brick, PLASTER: self._plaster, PLAIN: self._plain,
            ROOF: self._roof, CAR_PAINT: self._car_paint, CAR_GLASS: self._car_glass,
            TYRE: self._tyre, RIM: self._rim, METAL: self._metal, BARK: self._bark,
            FOLIAGE: self._foliage, WOOD: self._wood, CONCRETE: self._concrete,
            CLUTTER: self._clutter, SIGN: self._sign, LAMP: self._lamp,
        }

    def albedo(self, mat: np.ndarray, u: np.ndarray, v: np.ndarray, obj: np.ndarray,
               fp: np.ndarray) -> np.ndarray:
        """(n, 3) float32 linear albedo of n surface points."""
        # Sort by material once, shade each material's contiguous run, scatter back.
        order = np.argsort(mat, kind="stable")
        counts = np.bincount(mat, minlength=N_MATERIALS)
        ends = np.cumsum(counts)
        us, vs, objs, fps = u[order], v[order], obj[order], fp[order]
        res = np.empty((len(mat), 3), _F)
        for m in np.flatnonzero(counts):
            a, b = ends[m] - counts[m], ends[m]
            fn = self._fns.get(int(m))
            res[a:b] = 0.5 if fn is None else fn(us[a:b], vs[a:b], objs[a:b], fps[a:b])
        out = np.empty_like(res)
        out[order] = res
        return out

    # ------------------------------------------------------------------ ground
    def _asphalt(self, u, v, obj, fp):
        n = self.noise
        g = (_F(0.17) + _F(0.10) * (n.fbm(u, v, 0.3, 1, fp, tile=0) - _F(0.5))
             + _F(0.16) * (n.fbm(u, v, 7.0, 2, fp, tile=1) - _F(0.5)))
        av = np.abs(v)
        paint = np.zeros(len(u), _F)
        # Markings cover a few percent of the road: evaluate them only near where they are.
        near = np.flatnonzero((av < 0.3) | (np.abs(av - _F(3.5)) < 0.3) | (av > 3.5))
        if len(near):
            un, vn, an, fn = u[near], v[near], av[near], fp[near]
            dash = box_mask(_floor_mod(un, _F(9.0)), vn, 0.0, 3.0, -0.075, 0.075, fn)
            edge = line(an - _F(3.5), 0.075, fn)
            bays = line(_floor_mod(un, _F(6.0)) - _F(3.0), 0.06, fn) * ((an > 3.6) & (an < 5.6))
            paint[near] = np.maximum(np.maximum(dash, edge), bays)
        for s0, s1 in self.crossings:
            at = np.flatnonzero((u > s0 - 1.0) & (u < s1 + 1.0))
            if len(at):
                ua, va, fa = u[at], v[at], fp[at]
                inside = box_mask(ua, va, s0, s1, -5.5, 5.5, fa)
                stripes = box_mask(_floor_mod(va, _F(1.0)), ua, 0.0, 0.5, s0, s1, fa)
                paint[at] = np.maximum(paint[at], inside * stripes)
        for s in self.stop_lines:
            at = np.flatnonzero((np.abs(u - _F(s)) < 1.0) & (v < 0) & (v > -3.5))
            if len(at):
                paint[at] = np.maximum(paint[at], line(u[at] - _F(s), 0.2, fp[at]))
        wear = _F(0.7) + _F(0.3) * n.fbm(u, v, 1.5, 1, fp, tile=2)
        g = g + (_F(0.8) - g) * paint * wear
        return g[:, None] * np.array([1.0, 1.0, 1.04], _F)

    def _kerb(self, u, v, obj, fp):
        g = _F(0.50) + _F(0.12) * (self.noise.fbm(u, v, 4.0, 2, fp, tile=2) - _F(0.5))
        g = g * (_F(1.0) - _F(0.5) * joints(u, 1.0, 0.006, fp))
        return g[:, None] * np.array([1.0, 1.0, 0.98], _F)

    def _pavement(self, u, v, obj, fp):
        row = np.floor(v / _F(0.6))
        uu = u + _F(0.3) * _floor_mod(row, _F(2.0))
        cell = np.floor(uu / _F(0.6))
        tone = _F(0.46) + _F(0.16) * (rand01(cell, row, 5) - _F(0.5))
        grime = _F(0.12) * (self.noise.fbm(u, v, 1.2, 2, fp, tile=3) - _F(0.5))
        j = np.maximum(joints(uu, 0.6, 0.008, fp), joints(v, 0.6, 0.008, fp))
        g = (tone + grime) * (_F(1.0) - _F(0.55) * j)
        return g[:, None] * np.array([1.0, 0.97, 0.92], _F)

    def _ground(self, u, v, obj, fp):
        n = self.noise
        m = np.clip((n.fbm(u, v, 0.12, 1, fp, tile=0) - _F(0.42)) * _F(5.0), 0.0, 1.0)
        base = _mix(np.broadcast_to(np.array([0.17, 0.26, 0.08], _F), (len(u), 3)),
                    np.array([0.34, 0.28, 0.19], _F), m)
        detail = _F(0.55) + _F(0.9) * n.fbm(u, v, 3.0, 2, fp, tile=1)
        return base * detail[:, None]

    # ------------------------------------------------------------------ buildings
    def _windows(self, wall, u, v, obj, fp):
        bay, floor = self._bay.take(obj), self._floor.take(obj)
        fl = np.floor(v / floor)
        bi = np.floor(u / bay)
        lu = u - bi * bay
        lv = v - fl * floor
        ground = fl == 0
        r_bay = rand01(bi, fl * 977 + obj, 21)
        ww = bay * (_F(0.38) + _F(0.2) * self._rand[13].take(obj))
        wh = floor * (_F(0.42) + _F(0.15) * self._rand[14].take(obj))
        u0 = np.where(ground, _F(0.3), (bay - ww) * _F(0.5))
        u1 = np.where(ground, bay - _F(0.3), (bay + ww) * _F(0.5))
        v0 = np.where(ground, _F(0.5), _F(0.9))
        v1 = np.where(ground, floor - _F(0.45), _F(0.9) + wh)
        door = ground & (r_bay < 0.25)
        u0 = np.where(door, bay * _F(0.5) - _F(0.55), u0)
        u1 = np.where(door, bay * _F(0.5) + _F(0.55), u1)
        v0 = np.where(door, _F(0.0), v0)
        v1 = np.where(door, _F(2.2), v1)
        f = _F(0.08)
        frame = box_mask(lu, lv, u0 - f, u1 + f, v0 - f, v1 + f, fp) * (v > 0)
        out = wall.copy()
        # Frames and panes: only where a window is (about a third of a facade).
        w = np.flatnonzero(frame > 0)
        if len(w):
            lu, lv, u0, u1, v0, v1, fpw = lu[w], lv[w], u0[w], u1[w], v0[w], v1[w], fp[w]
            r_bay, upper = r_bay[w], ~ground[w]
            glass = box_mask(lu, lv, u0, u1, v0, v1, fpw) * (v[w] > 0)
            mull = np.maximum(line(lu - (u0 + u1) * _F(0.5), 0.03, fpw),
                              line(lv - (v0 + (v1 - v0) * _F(0.7)), 0.03, fpw)) * upper
            frame_col = np.where((self._rand[15].take(obj[w]) < 0.6)[:, None], _F(0.85), _F(0.12))
            pane = np.array([0.07, 0.09, 0.12], _F)[None, :] * (_F(0.5) + r_bay)[:, None]
            pane += (_F(0.12) * np.clip((lv - v0) / np.maximum(v1 - v0, _F(0.1)), 0, 1))[:, None]
            curtain = (r_bay > 0.72) & upper
            pane = np.where(curtain[:, None], np.array([0.55, 0.48, 0.40], _F) *
                            (_F(0.8) + _F(0.2) * joints(lu, 0.15, 0.03, fpw))[:, None], pane)
            ww = _mix(out[w], frame_col, frame[w])
            out[w] = _mix(ww, pane, glass * (_F(1.0) - mull))
        # Floor bands (cornices) between storeys.
        band = line(v - fl * floor - _F(0.15), 0.1, fp) * (fl > 0)
        return _mix(out, np.array([0.8, 0.78, 0.74], _F), band * _F(0.6))

    def _brick(self, u, v, obj, fp):
        course = np.floor(v / _F(0.075))
        uu = u + _F(0.12) * _floor_mod(course, _F(2.0))
        brick = np.floor(uu / _F(0.25))
        tone = _F(0.8) + _F(0.4) * rand01(brick, course, obj + 3)
        mortar = np.maximum(joints(uu, 0.25, 0.006, fp), joints(v, 0.075, 0.005, fp))
        base = self._colour[1].take(obj, axis=0) * tone[:, None]
        wall = _mix(base, np.array([0.55, 0.53, 0.5], _F), mortar)
        return self._windows(wall, u, v, obj, fp)

    def _plaster(self, u, v, obj, fp):
        n = self.noise
        k = (_F(0.85) + _F(0.3) * n.fbm(u, v, 0.5, 2, fp, tile=2)
             + _F(0.10) * (n.fbm(u, v, 9.0, 1, fp, tile=3) - _F(0.5)))
        wall = self._colour[2].take(obj, axis=0) * k[:, None]
        return self._windows(wall, u, v, obj, fp)

    def _plain(self, u, v, obj, fp):
        k = _F(0.98) + _F(0.04) * (self.noise.fbm(u, v, 0.08, 2, fp, tile=1) - _F(0.5))
        return self._colour[3].take(obj, axis=0) * k[:, None]

    def _roof(self, u, v, obj, fp):
        g = _F(0.22) + _F(0.12) * (self.noise.fbm(u, v, 4.0, 2, fp, tile=0) - _F(0.5))
        return g[:, None] * np.ones(3, _F)

    # ------------------------------------------------------------------ vehicles
    def _car_paint(self, u, v, obj, fp):
        col = self._colour[4].take(obj, axis=0)
        k = _F(0.92) + _F(0.16) * (self.noise.fbm(u, v, 2.0, 2, fp, tile=2) - _F(0.5))
        seams = joints(u, 1.1, 0.01, fp) * (v > 0.45) * (v < 1.0)
        sill = box_mask(u, v, -1e3, 1e3, 0.0, 0.45, fp)
        out = col * k[:, None]
        out = _mix(out, np.array([0.06, 0.06, 0.06], _F), np.maximum(seams * _F(0.8), sill * _F(0.7)))
        lamp = box_mask(_floor_mod(u, _F(1.8)), v, 0.1, 0.4, 0.75, 0.9, fp)
        return _mix(out, np.array([0.85, 0.8, 0.6], _F), lamp * _F(0.5))

    def _car_glass(self, u, v, obj, fp):
        col = self._colour[4].take(obj, axis=0)
        refl = np.clip((v - _F(1.0)) * _F(1.5), 0.0, 1.0)
        out = np.array([0.04, 0.05, 0.07], _F) + (_F(0.25) * refl)[:, None]
        pillar = joints(u, 1.15, 0.06, fp)
        return _mix(out, col, pillar)

    def _tyre(self, u, v, obj, fp):
        g = _F(0.04) + _F(0.02) * joints(u, 0.08, 0.01, fp)
        return g[:, None] * np.ones(3, _F)

    def _rim(self, u, v, obj, fp):
        r = np.sqrt(u * u + v * v)
        spoke = joints(np.arctan2(v, u) * _F(0.2), _F(2 * np.pi * 0.2 / 5), 0.04, fp)
        g = np.where(r < 0.2, _F(0.5) - _F(0.3) * spoke, _F(0.05))
        return g[:, None] * np.ones(3, _F)

    # ------------------------------------------------------------------ street furniture
    def _metal(self, u, v, obj, fp):
        g = _F(0.38) + _F(0.1) * (self.noise.fbm(u * _F(0.2), v, 0.8, 2, fp, tile=3) - _F(0.5))
        g = g * (_F(1.0) - _F(0.5) * joints(v, 1.5, 0.02, fp))
        return g[:, None] * np.array([0.95, 1.0, 1.05], _F)

    def _bark(self, u, v, obj, fp):
        k = _F(0.6) + _F(0.8) * self.noise.fbm(u * _F(3.0), v * _F(0.6), 2.0, 3, fp, tile=1)
        return np.array([0.25, 0.17, 0.10], _F) * k[:, None]

    def _foliage(self, u, v, obj, fp):
        n = self.noise
        k = _F(0.35) + _F(1.3) * n.fbm(u, v, 3.0, 3, fp, tile=0)
        hue = n.fbm(u, v, 0.6, 1, fp, tile=1)
        col = _mix(np.broadcast_to(np.array([0.10, 0.24, 0.05], _F), (len(u), 3)),
                   np.array([0.22, 0.30, 0.08], _F), hue)
        return col * k[:, None]

    def _wood(self, u, v, obj, fp):
        slat = np.floor(u / _F(0.12))
        tone = _F(0.75) + _F(0.5) * rand01(slat, obj, 7)
        grain = _F(0.85) + _F(0.3) * self.noise.fbm(u * _F(6.0), v * _F(0.4), 2.0, 2, fp, tile=2)
        gap = joints(u, 0.12, 0.012, fp)
        col = np.array([0.42, 0.30, 0.18], _F) * (tone * grain)[:, None]
        return col * (_F(1.0) - _F(0.8) * gap)[:, None]

    def _concrete(self, u, v, obj, fp):
        g = _F(0.52) + _F(0.14) * (self.noise.fbm(u, v, 0.7, 3, fp, tile=3) - _F(0.5))
        j = np.maximum(joints(u, 2.4, 0.01, fp), joints(v, 1.2, 0.01, fp))
        holes = box_mask(_floor_mod(u, _F(0.6)), _floor_mod(v, _F(0.6)), 0.28, 0.32, 0.28, 0.32, fp)
        g = g * (_F(1.0) - _F(0.4) * np.maximum(j, holes))
        return g[:, None] * np.array([1.0, 0.99, 0.96], _F)

    def _clutter(self, u, v, obj, fp):
        col = self._colour[5].take(obj, axis=0)
        k = _F(0.85) + _F(0.3) * self.noise.fbm(u, v, 1.5, 2, fp, tile=2)
        label = box_mask(_floor_mod(u, _F(0.7)), v, 0.1, 0.4, 0.45, 0.65, fp)
        return _mix(col * k[:, None], np.array([0.9, 0.9, 0.9], _F), label)

    def _sign(self, u, v, obj, fp):
        col = self._colour[6].take(obj, axis=0)
        inner = box_mask(u, v, 0.06, 0.54, 0.06, 0.54, fp)
        mark = box_mask(u, v, 0.2, 0.4, 0.15, 0.45, fp)
        out = _mix(np.full((len(u), 3), 0.9, _F), col, inner)
        return _mix(out, np.array([0.9, 0.9, 0.9], _F), mark)

    def _lamp(self, u, v, obj, fp):
        return np.full((len(u), 3), 0.7, _F)


def sky(d: np.ndarray) -> np.ndarray:
    """(n, 3) linear sky radiance for map-frame ray directions (n, 3)."""
    e = d[:, 2] / np.linalg.norm(d, axis=1)
    t = np.clip(e * _F(2.5), 0.0, 1.0) ** _F(0.7)
    return (SKY_HORIZON + (SKY_ZENITH - SKY_HORIZON) * t[:, None]).astype(_F) * _F(1.25)


def light(albedo: np.ndarray, ndl: np.ndarray, hemi: np.ndarray) -> np.ndarray:
    """Lambertian radiance (n, 3): sun term `ndl` = max(n . sun, 0) and sky term `hemi`
    (the visible fraction of the sky hemisphere, from the normal's z), both (n,)."""
    out = np.empty_like(albedo)
    for c in range(3):
        out[:, c] = albedo[:, c] * (ndl * SUN_COLOUR[c] + hemi * AMBIENT[c])
    return out
