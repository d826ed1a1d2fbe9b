"""Copy a KITTI-layout sequence with the colour cameras' images given a look the training
never saw (issue 38's third bound, benchmarks/RESULTS_adaptation.md).

The look, "sodium dusk": every image of cameras 2 and 3, as display values x in [0, 1],
becomes

    y = clip(gain * x ** gamma * cast, 0, 1),   gamma 1.8, gain 0.85, cast (1.0, 0.62, 0.32)

the same in every frame and both cameras (so the views still match one another): a dark,
steep tone curve under an orange street-lamp cast. Depth, LiDAR, poses and calibration are
copied as they are. The training's photometric changes reach gamma 0.8..1.25 x 0.85..1.15
and per-channel gains of 0.88..1.12 around daylight colour statistics
(pipeline/training/augment.py, pipeline/training/appearance.py); this blue channel is a third
of the red one.

    .venv/bin/python scripts/appearance_shift.py SRC_ROOT DST_ROOT [--name 00]

SRC_ROOT/DST_ROOT are KITTI odometry roots (sequences/NAME, poses/NAME.txt).
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
from PIL import Image

GAMMA, GAIN, CAST = 1.8, 0.85, (1.0, 0.62, 0.32)


def shift(image: np.ndarray, gamma: float = GAMMA, gain: float = GAIN,
          cast: tuple[float, float, float] = CAST) -> np.ndarray:
    """(H, W, 3) uint8 -> (H, W, 3) uint8 with the look above."""
    x = image.astype(np.float64) / 255.0
    y = gain * x ** gamma * np.asarray(cast, np.float64)
    return np.round(np.clip(y, 0.0, 1.0) * 255.0).astype(np.uint8)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", type=Path)
    p.add_argument("dst", type=Path)
    p.add_argument("--name", default="00")
    a = p.parse_args(argv)
    src, dst = a.src / "sequences" / a.name, a.dst / "sequences" / a.name
    if dst.exists():
        raise SystemExit(f"{dst} exists")
    shutil.copytree(src, dst)
    (a.dst / "poses").mkdir(parents=True, exist_ok=True)
    shutil.copy2(a.src / "poses" / f"{a.name}.txt", a.dst / "poses" / f"{a.name}.txt")
    n = 0
    for cam in (2, 3):
        for f in sorted((dst / f"image_{cam}").glob("*.png")):
            Image.fromarray(shift(np.asarray(Image.open(f).convert("RGB")))).save(f)
            n += 1
    (dst / "appearance.json").write_text(json.dumps(
        {"transform": "y = clip(gain * x**gamma * cast)", "gamma": GAMMA, "gain": GAIN,
         "cast": list(CAST), "cameras": [2, 3], "source": str(src)}, indent=1))
    print(f"wrote {dst}: {n} images shifted")


if __name__ == "__main__":
    main()
