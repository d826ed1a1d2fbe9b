"""Which stereo points orb-stereo keeps as landmarks (`orb_stereo.select_landmarks`).

Simulated keyframes, KITTI's rig (f b = 388 px m): every true depth is known, so the bias
of the kept depths can be measured. The drift figures this fixes are in
benchmarks/RESULTS_poses.md (synthetic highways: drift 3.1-15.7 % before, 0.1-0.5 % after;
KITTI 06 1.10 % before, 1.05 % after).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from configs.poses import StereoOrbConfig
from slam_adapters.orb_stereo import select_landmarks

FB = 718.856 * 0.54


def _keyframe(z_true, seed=0, matched_px=0.5, refined_px=0.1):
    rng = np.random.default_rng(seed)
    d = FB / z_true
    z = FB / (d + rng.normal(0, refined_px, d.shape))
    z_match = FB / (d + rng.normal(0, matched_px, d.shape))
    return z, z_match


def test_the_depth_cut_does_not_bias_the_kept_depths():
    """Features 45-75 m away around the 60 m cut (a highway's far buildings), refined
    disparities 0.3 px off, matched ones 0.5 px: cutting on the refined depth keeps the
    points measured too near (kept depths 0.7 % shorter than all depths); cutting on the
    matched keypoints' depth, another draw, keeps the bias that every depth from a noisy
    disparity has (+0.2 %, E[1 / d]). Bound: 4 standard errors of the mean (0.07 % each)."""
    z_true = np.random.default_rng(1).uniform(45.0, 75.0, 8000)
    z, z_match = _keyframe(z_true, refined_px=0.3)
    cfg = StereoOrbConfig(min_keyframe_points=0)
    keep = select_landmarks(z, z_match, cfg)
    every = np.mean(z / z_true - 1)
    kept = z[keep] / z_true[keep] - 1
    assert abs(kept.mean() - every) < 4 * kept.std() / np.sqrt(keep.sum())
    old = (z >= cfg.min_depth_m) & (z <= cfg.max_depth_m)  # the cut as it was
    assert np.mean(z[old] / z_true[old] - 1) < every - 0.005


def test_a_keyframe_with_few_near_points_keeps_the_far_ones():
    """A highway keyframe (150 points within 30 m) keeps every point up to far_depth_m;
    a street's (250 within 30 m) cuts at max_depth_m."""
    cfg = StereoOrbConfig()
    far = np.linspace(70.0, 900.0, 500)
    highway = np.concatenate([np.full(150, 20.0), far, [1500.0]])
    z = highway.copy()
    z[3] = np.nan  # refinement failed
    keep = select_landmarks(z, highway, cfg)
    assert keep.sum() == 149 + 500 and not keep[3] and not keep[-1]  # not beyond 1000 m
    street = np.concatenate([np.full(250, 20.0), far])
    keep = select_landmarks(street, street, cfg)
    assert keep.sum() == 250 and keep[:250].all()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["highway", "traffic"])
def test_orb_stereo_on_a_held_out_synthetic_scene(tmp_path, kind):
    """Issue 20's bound: drift at most 1.5 % with no frame lost, on seed 905 (not looked at
    while the landmark rule was chosen). Measured 0.48 % (highway, 186 m at 114 km/h; 2.10 %
    before the rule) and 0.13 % (traffic)."""
    from configs.loading import load
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from slam_adapters.metrics import drift
    from slam_adapters.registry import get_pose_source
    from slam_adapters.trajectory import PoseStatus

    root = Path(__file__).resolve().parents[1]
    cfg = load(SynthConfig, root / "configs" / f"synth_{kind}.yaml", {"seed": 905})
    seq = generate_sequence(cfg, tmp_path, kind, progress=False)
    traj = get_pose_source("orb-stereo").estimate(seq, progress=False)
    assert traj.count(PoseStatus.LOST) == 0
    assert drift(traj, seq.gt_poses)["translation_percent"] <= 1.5
