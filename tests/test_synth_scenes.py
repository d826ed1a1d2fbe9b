"""Synthetic highway and traffic scenes (configs/synth_highway.yaml, synth_traffic.yaml), and
the default world left as it was.

The world options added for them draw nothing at their defaults and are left out of
config dumps, so a default world is the same world, with the same synth.json and cache
keys, as before they existed: the hash below was taken with the generator before the
options were added (the whole 4-frame sequence's files were compared byte for byte then
as well: identical). The world's coordinates are hashed rounded to 1e-6: their last bits
differ between CPUs (the same generator gave another exact hash on an Intel Xeon with
AVX-512 than on the AMD EPYC where the first hash was taken; on the Xeon the generator of
before the options, commit 8ccd682~1, gives the same arrays to the bit as today's).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from configs.loading import load
from configs.synth import SynthConfig, WorldConfig
from pipeline.data.synth import build_world
from pipeline.data.synth.generate import synth_record

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_WORLD_SHA256 = "27e762902fffd22aa528fbd8b6c69f38ff99a50f7e9c066784378e1df45a1a26"


def _world_hash(cfg: SynthConfig) -> str:
    w = build_world(cfg)
    h = hashlib.sha256()
    for a in (w.static.vertices, w.static.triangles, w.poses(), *[c.T_M_car for c in w.cars],
              w.exposure, w.sun):
        a = np.ascontiguousarray(a)
        if a.dtype.kind == "f":
            a = np.round(a, 6) + 0.0  # + 0.0: no negative zeros
        h.update(a.tobytes())
    h.update(json.dumps(synth_record(cfg), sort_keys=True).encode())
    return h.hexdigest()


def test_the_default_world_is_unchanged():
    assert _world_hash(SynthConfig(seed=7, frames=30, width=96, height=32)) == \
        DEFAULT_WORLD_SHA256
    assert set(WorldConfig().model_dump()) == {"parked_cars", "trees", "low_texture",
                                               "max_speed", "stop"}
    assert "pace_cars" in WorldConfig(pace_cars=2).model_dump()


def _scene(kind: str, seed: int, frames: int = 40):
    cfg = load(SynthConfig, ROOT / "configs" / f"synth_{kind}.yaml", {"seed": seed, "frames": frames})
    return cfg, build_world(cfg)


def test_highway_is_fast_and_bare():
    cfg, world = _scene("highway", 901)
    speed = np.linalg.norm(np.diff(world.poses()[:, :3, 3], axis=0), axis=1) * cfg.fps
    assert speed.min() > 100 / 3.6  # 100+ km/h throughout (measured 104-115)
    # No lamps, trees, parked cars or clutter, buildings 30 m back: less geometry than the
    # street of the same seed.
    street = build_world(SynthConfig(seed=901, frames=40))
    assert len(world.static.vertices) < len(street.static.vertices)


def test_traffic_keeps_cars_in_view():
    cfg, world = _scene("traffic", 902)
    T_w_cam = world.poses()
    ahead = []
    for i in range(cfg.frames):
        n = 0
        for T in world.dynamic_poses(i).values():
            x = np.linalg.inv(T_w_cam[i]) @ T[:, 3]  # car origin in cam0 at frame i
            n += bool(3.0 < x[2] < 40.0 and abs(x[0]) < 0.6 * x[2])
        ahead.append(n)
    assert min(ahead) >= 4  # at least 4 moving cars ahead within 40 m in every frame
    speed = np.linalg.norm(np.diff(T_w_cam[:, :3, 3], axis=0), axis=1)
    assert (speed == 0).sum() >= 3  # stop-and-go: the ego stands a while


@pytest.mark.parametrize("bad", [{"curve_radius_m": [90.0, 30.0]}, {"cruise_min": 0.0},
                                 {"pace_cars": 99}])
def test_bad_world_options(bad):
    from afmap_core.errors import ConfigError
    from configs.synth import make_synth_config
    with pytest.raises(ConfigError, match=next(iter(bad))):
        make_synth_config({"world": bad})
