"""The paper's loss on a 2x2 example worked out by hand."""
from __future__ import annotations

import pytest
import torch

from afnet.loss import afnet_loss
from afnet.model import DepthResult
from afnet.validation import InputShapeError


def _t(rows, grad=False):
    return torch.tensor(rows, dtype=torch.float32).view(1, 1, 2, 2).requires_grad_(grad)


def _result(**fields):
    base = dict(d_fuse=_t([[10, 3], [25, 5]]), d_single=_t([[12, 7], [20, 12]], True),
                d_multi=_t([[9, 1], [30, 5]], True), conf_single_raw=_t([[0.5, 0.1], [1.0, 0.2]], True),
                conf_multi_raw=_t([[0.9, 0.0], [0.0, 0.7]], True))
    base.update(fields)
    zeros = torch.zeros(1, 1, 2, 2)
    return DepthResult(M_single=zeros, M_multi=zeros, M_warp=zeros, **base)


GT = _t([[10, 0], [20, 5]])  # top-right pixel has no ground truth


def test_hand_computed_terms():
    r = _result()
    terms = afnet_loss(r, GT)
    # L1 over the 3 valid pixels (10, 20, 5):
    assert terms.depth_single.item() == pytest.approx((2 + 0 + 7) / 3)
    assert terms.depth_multi.item() == pytest.approx((1 + 10 + 0) / 3)
    assert terms.depth_fuse.item() == pytest.approx((0 + 5 + 0) / 3)
    # Omega_s drops the pixel with error 7 >= gt 5; targets 1 - 2/10 = 0.8 and 1.
    assert terms.conf_single.item() == pytest.approx((abs(0.5 - 0.8) + abs(1.0 - 1.0)) / 2)
    # Omega_m keeps all three; targets 0.9, 0.5, 1.0.
    assert terms.conf_multi.item() == pytest.approx((0.0 + 0.5 + 0.3) / 3)
    assert terms.total.item() == pytest.approx(3 + 11 / 3 + 5 / 3 + 0.15 + 0.8 / 3)
    assert afnet_loss(r, GT, fused_weight=0).total.item() == pytest.approx(3 + 11 / 3 + 0.15 + 0.8 / 3)


def test_confidence_target_does_not_pull_depth():
    r = _result()
    afnet_loss(r, GT).total.backward()
    # d_single's gradient is the L1 term's alone: sign(error) / 3 on valid pixels.
    assert torch.allclose(r.d_single.grad, _t([[1 / 3, 0], [0, 1 / 3]]))
    assert torch.allclose(r.conf_multi_raw.grad, _t([[0, 0], [-1 / 3, -1 / 3]]))


def test_no_valid_pixels_gives_zero_not_nan():
    terms = afnet_loss(_result(), torch.zeros(1, 1, 2, 2))
    assert terms.total.item() == 0.0


def test_shape_mismatch_is_reported():
    with pytest.raises(InputShapeError, match="input resolution"):
        afnet_loss(_result(), torch.zeros(1, 1, 4, 4))


def test_ground_truth_outside_the_depth_range_is_left_out():
    # GT 10, 0 (missing), 20, 5 with range 6..15: only the pixel at 10 m counts.
    terms = afnet_loss(_result(), GT, depth_range=(6.0, 15.0))
    assert terms.depth_single.item() == pytest.approx(2.0)
    assert terms.depth_multi.item() == pytest.approx(1.0)
    assert terms.depth_fuse.item() == pytest.approx(0.0)
    assert terms.conf_single.item() == pytest.approx(abs(0.5 - 0.8))
    # The bounds themselves count.
    assert afnet_loss(_result(), GT, depth_range=(5.0, 20.0)).depth_single.item() == pytest.approx(3.0)
