"""Deterministic procedural noise, vectorised over numpy arrays of surface points.

Two kinds, both pure functions of surface coordinates (no random state at
evaluation time), so a texture gives the same value at the same surface point
in every view and every run:

- `rand01(a, b, seed)`: an integer hash to [0, 1), for per-cell values (one
  brick, one slab, one window, one object).
- `NoiseBank`: smooth value noise baked once into tileable textures (built from
  the world seed) and sampled with `cv2.remap`, about ten times faster than
  evaluating lattice noise per pixel in numpy. Octaves use different tiles,
  rotations and non-power-of-two scales so that the tiling does not repeat
  visibly.

Band-limiting: the shading functions take `fp`, the footprint of one pixel on
the surface in metres, and fade detail finer than about two pixels to its mean,
so distant surfaces do not alias into view-dependent speckle.
"""
from __future__ import annotations

import cv2
import numpy as np

_F = np.float32
_A = np.uint32(0x8DA6B343)
_B = np.uint32(0xD8163841)
_C = np.uint32(0xCB1AB31F)


def _mix(h: np.ndarray) -> np.ndarray:
    """lowbias32 finaliser: a well-mixed uint32 from a uint32."""
    h = h ^ (h >> np.uint32(16))
    h = h * np.uint32(0x7FEB352D)
    h = h ^ (h >> np.uint32(15))
    h = h * np.uint32(0x846CA68B)
    return h ^ (h >> np.uint32(16))


def _u32(k) -> np.ndarray:
    return np.asarray(k).astype(np.int64).astype(np.uint32)


def hash_u32(a, b=0, seed=0) -> np.ndarray:
    """uint32 hash of up to two integer arrays (broadcast) and a seed."""
    with np.errstate(over="ignore"):
        return _mix(_u32(a) * _A + _u32(b) * _B + _u32(seed) * _C)


def rand01(a, b=0, seed=0) -> np.ndarray:
    """float32 in [0, 1) from integer keys."""
    return (hash_u32(a, b, seed) >> np.uint32(8)).astype(_F) * _F(1.0 / (1 << 24))


def lattice_noise(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Smooth 2D value noise in [0, 1], unit lattice, evaluated exactly anywhere (float64).

    Slower than `NoiseBank` but unbounded and exact: used for the terrain, which
    the mesh builder and the vehicle poses must agree on.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    xf, yf = np.floor(x), np.floor(y)
    fx, fy = x - xf, y - yf
    xi, yi = xf.astype(np.int64), yf.astype(np.int64)
    a = rand01(xi, yi, seed).astype(np.float64)
    b = rand01(xi + 1, yi, seed).astype(np.float64)
    c = rand01(xi, yi + 1, seed).astype(np.float64)
    d = rand01(xi + 1, yi + 1, seed).astype(np.float64)
    sx = fx * fx * (3.0 - 2.0 * fx)
    sy = fy * fy * (3.0 - 2.0 * fy)
    top = a + (b - a) * sx
    bot = c + (d - c) * sx
    return top + (bot - top) * sy


def band_weight(freq: float, fp) -> np.ndarray:
    """1 where a pattern of `freq` cycles/m spans >= 4 pixels, 0 at <= 2 pixels."""
    return np.clip(_F(2.0) - _F(4.0 * freq) * fp, 0.0, 1.0).astype(_F)


class NoiseBank:
    """Tileable smooth value-noise textures, sampled at surface coordinates in metres.

    Each tile has `cells` lattice cells a side and `px` texels per cell; one
    lattice cell is one noise "feature", so sampling at `x * freq` gives noise
    of about `freq` features per metre.
    """

    def __init__(self, seed: int, tiles: int = 4, cells: int = 128, px: int = 4):
        rng = np.random.default_rng([seed, 0x5EED])
        self.size = cells * px
        self.px = px
        self.tiles = []
        pad = 3
        for _ in range(tiles):
            grid = rng.random((cells, cells), dtype=np.float64).astype(np.float32)
            wrapped = np.pad(grid, pad, mode="wrap")
            up = cv2.resize(wrapped, None, fx=px, fy=px, interpolation=cv2.INTER_CUBIC)
            tile = up[pad * px:(pad + cells) * px, pad * px:(pad + cells) * px]
            self.tiles.append(np.ascontiguousarray(np.clip(tile, 0.0, 1.0)))
        # Rotation and offset per octave, so octaves do not line up with each other.
        ang = rng.uniform(0, np.pi, 16)
        self._rot = np.stack([np.cos(ang), np.sin(ang)], 1).astype(np.float32)
        self._off = rng.uniform(0, self.size, (16, 2)).astype(np.float32)

    def sample(self, x: np.ndarray, y: np.ndarray, tile: int = 0, octave: int = 0) -> np.ndarray:
        """Noise in [0, 1] at lattice coordinates (x, y) (1-D arrays), bilinear."""
        n = x.shape[0]
        if n == 0:
            return np.zeros(0, _F)
        c, s = self._rot[octave % 16] * _F(self.px)
        ox, oy = self._off[octave % 16]
        size, inv = _F(self.size), _F(1.0 / self.size)
        mx = x * c - y * s + ox
        mx -= np.floor(mx * inv) * size
        my = x * s + y * c + oy
        my -= np.floor(my * inv) * size
        cols = 1024
        rows = -(-n // cols)
        pad = rows * cols - n
        if pad:
            mx = np.concatenate([mx, np.zeros(pad, _F)])
            my = np.concatenate([my, np.zeros(pad, _F)])
        out = cv2.remap(self.tiles[tile % len(self.tiles)], mx.reshape(rows, cols),
                        my.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return out.reshape(-1)[:n]

    def fbm(self, x: np.ndarray, y: np.ndarray, freq: float, octaves: int, fp=0.0,
            tile: int = 0, gain: float = 0.5, lacunarity: float = 2.13) -> np.ndarray:
        """Fractal sum around 0.5 (roughly [0, 1]) of noise with `freq` features per metre.

        Octaves finer than the pixel footprint `fp` (metres) fade to their mean.
        """
        total = np.zeros(x.shape, dtype=_F)
        norm = 0.0
        amp = 1.0
        f = freq
        for o in range(octaves):
            w = band_weight(f, fp) * _F(amp)
            if np.any(w > 0):
                total += w * (self.sample(x * _F(f), y * _F(f), tile + o, o + 4 * tile) - _F(0.5))
            norm += amp
            amp *= gain
            f *= lacunarity
        return _F(0.5) + total / _F(norm)


def line(d: np.ndarray, half_width: float, fp) -> np.ndarray:
    """Coverage in [0, 1] of a line of `half_width` at signed distance `d`, box-filtered."""
    fp = np.maximum(fp, _F(1e-4))
    cover = np.clip((_F(half_width) + fp * _F(0.5) - np.abs(d)) / fp, 0.0, 1.0)
    return (cover * np.minimum(_F(1.0), _F(2.0 * half_width) / fp)).astype(_F)


def joints(u: np.ndarray, period, half_width: float, fp) -> np.ndarray:
    """Coverage of joint lines every `period` metres along `u` (bricks, slabs, seams)."""
    q = u / period
    d = (q - np.round(q)) * period
    return line(d, half_width, fp)


def box_mask(u: np.ndarray, v: np.ndarray, u0, u1, v0, v1, fp) -> np.ndarray:
    """Filtered coverage of the rectangle [u0, u1] x [v0, v1]."""
    fp = np.maximum(fp, _F(1e-4))
    cu = np.clip((np.minimum(u - u0, u1 - u) / fp) + _F(0.5), 0.0, 1.0)
    cv = np.clip((np.minimum(v - v0, v1 - v) / fp) + _F(0.5), 0.0, 1.0)
    return (cu * cv).astype(_F)
