"""The stereo reference (pipeline.experiments.stereo_reference) against a generated world's
dense depth, and on the real KITTI 06 pair."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.experiments.stereo_reference import STEREO_PROTOCOL, stereo_depth

SHARED_06 = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_odometry" / "sequences" / "06"


def test_stereo_depth_matches_a_generated_world_where_it_is_kept(tmp_path):
    """On the generator's colour stereo pair (cameras 2 and 3, turned grey), the
    left-right-checked SGBM depth covers a good part of the image and agrees with the dense
    ground truth within a few per cent."""
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from slam_adapters.base import grey_image

    seq = generate_sequence(SynthConfig(seed=31, frames=2, width=640, height=192, cameras=(2, 3),
                                        lidar=False, dynamic_masks=False),
                            tmp_path, "00", progress=False)
    K = seq.calib.K(2)
    d = stereo_depth(grey_image(seq, 1, 2), grey_image(seq, 1, 3), float(K[0, 0]), seq.calib.baseline(3, 2))
    gt = seq.dense_depth(1, 2)
    m = STEREO_PROTOCOL.valid_mask(d) & (gt > 0)
    assert m.mean() > 0.25
    rel = np.abs(d[m] - gt[m]) / gt[m]
    # At 640 px (f 365 px) a 40 m point has 5 px of disparity: 0.5 px is 10 %.
    assert np.median(rel) < 0.03 and np.mean(rel < 0.1) > 0.8


@pytest.mark.skipif(not SHARED_06.is_dir(), reason=f"needs the KITTI 06 excerpt at {SHARED_06}")
def test_stereo_depth_on_kitti_06_is_dense_and_in_the_road_range():
    from pipeline.data.sequence_spec import open_sequence

    seq = open_sequence(str(SHARED_06), progress=False)
    K = seq.calib.K(0)
    d = stereo_depth(seq.image(10, 0), seq.image(10, 1), float(K[0, 0]), seq.calib.baseline(1, 0))
    kept = STEREO_PROTOCOL.valid_mask(d)
    assert kept.sum() / STEREO_PROTOCOL.crop_mask(*d.shape).sum() > 0.5
    assert 8 < np.median(d[kept]) < 25  # a road with cars and trees either side
