"""Scoring depth frame by frame: per-frame metrics rows, their means and their CSV.

`FrameScorer.score(frame, name, depth, gt)` takes a depth map and its ground truth,
both (H, W) float metres at the image's own size (0 = no ground truth), and keeps one
row: the KITTI protocol's metrics raw (`kitti`) and with per-image median scaling
(`kitti_median`, with its `scale_ratio`), and the AFNet protocol's (`afnet`), each a
`depth_metrics` dict or None for a frame without valid ground truth. `summary()` is
their means (`mean_metrics`, `scale_ratio_summary`); `csv_text()` is one line per
frame and a last `mean` line, an empty cell where a metric is missing.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field

import numpy as np

from pipeline.evaluation.depth_metrics import (
    AFNET_PROTOCOL, METRIC_NAMES, DepthProtocol, depth_metrics, mean_metrics,
    scale_ratio_summary)


@dataclass
class FrameScorer:
    """Per-frame metrics of written depth against projected LiDAR, and their means.

    protocol: the KITTI protocol (Garg or Eigen crop), scored raw and median-scaled;
    the AFNet protocol is scored raw beside it.
    """

    protocol: DepthProtocol
    rows: list[dict] = field(default_factory=list)

    def score(self, frame: int, name: str, depth: np.ndarray, gt: np.ndarray) -> dict:
        row = {"frame": frame, "name": name,
               "kitti": depth_metrics(depth, gt, self.protocol),
               "kitti_median": depth_metrics(depth, gt, self.protocol, median_scaling=True),
               "afnet": depth_metrics(depth, gt, AFNET_PROTOCOL)}
        self.rows.append(row)
        return row

    def summary(self) -> dict:
        return {"kitti": mean_metrics([r["kitti"] for r in self.rows]),
                "kitti_median": mean_metrics([r["kitti_median"] for r in self.rows]),
                "scale_ratio": scale_ratio_summary([r["kitti_median"] for r in self.rows]),
                "afnet": mean_metrics([r["afnet"] for r in self.rows])}

    def csv_text(self) -> str:
        cols = ["frame", "name", "valid_pixels"]
        for group in ("kitti", "kitti_median", "afnet"):
            cols += [f"{group}_{m}" for m in METRIC_NAMES]
        cols.append("scale_ratio")
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(cols)
        for r in self.rows:
            k = r["kitti"] or {}
            line = [r["frame"], r["name"], k.get("valid_pixels", 0)]
            for group in ("kitti", "kitti_median", "afnet"):
                m = r[group] or {}
                line += [_num(m.get(n)) for n in METRIC_NAMES]
            line.append(_num((r["kitti_median"] or {}).get("scale_ratio")))
            w.writerow(line)
        s = self.summary()
        line = ["mean", f"{s['kitti']['frames']} frames", ""]
        for group in ("kitti", "kitti_median", "afnet"):
            line += [_num(s[group][n]) for n in METRIC_NAMES]
        line.append(_num(s["scale_ratio"]["median"]))
        w.writerow(line)
        return buf.getvalue()


def _num(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return repr(float(v))
