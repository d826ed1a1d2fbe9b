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


def test_ground_truth_outside_the_model_depth_range_is_left_out():
    # GT 10, 0 (missing), 20, 5 with range 6..15: only the pixel at 10 m counts.
    terms = afnet_loss(_result(), GT, model_depth_range=(6.0, 15.0))
    assert terms.depth_single.item() == pytest.approx(2.0)
    assert terms.depth_multi.item() == pytest.approx(1.0)
    assert terms.depth_fuse.item() == pytest.approx(0.0)
    assert terms.conf_single.item() == pytest.approx(abs(0.5 - 0.8))
    # The bounds themselves count.
    assert afnet_loss(_result(), GT, model_depth_range=(5.0, 20.0)).depth_single.item() == pytest.approx(3.0)


def _volume_case():
    """A 1x1 cell grid (4x4 input) with 5 log-spaced planes 1..16 m and d* = 4 m (plane 2)."""
    from afnet.cost_volume import log_depth_bins

    planes = log_depth_bins(1.0, 16.0, 5)  # 1, 2, 4, 8, 16
    gt = torch.zeros(1, 1, 4, 4)
    gt[0, 0, 2, 2] = 4.0  # the cell's centre pixel
    return planes, gt, (gt > 0).float()


def test_cost_volume_loss_by_hand():
    from afnet.loss import cost_volume_loss

    planes, gt, valid = _volume_case()
    peaked = torch.tensor([-50.0, -50.0, 50.0, -50.0, -50.0]).view(1, 5, 1, 1)
    assert cost_volume_loss(peaked, gt, planes, valid).item() == pytest.approx(0.0, abs=1e-6)
    # Uniform logits: soft-argmax is the mean log-plane (log 4, the right answer here) and
    # the cross-entropy is log 5.
    flat = torch.zeros(1, 5, 1, 1)
    assert cost_volume_loss(flat, gt, planes, valid).item() == pytest.approx(0.1 * torch.log(torch.tensor(5.0)).item())
    # A peak one plane too far: |log 8 - log 4| + 0.1 * 100.
    wrong = torch.tensor([-50.0, -50.0, -50.0, 50.0, -50.0]).view(1, 5, 1, 1)
    assert cost_volume_loss(wrong, gt, planes, valid).item() == pytest.approx(
        torch.log(torch.tensor(2.0)).item() + 0.1 * 100, rel=1e-4)
    # No ground truth in the cell: zero, with a gradient path.
    zero = cost_volume_loss(wrong.clone().requires_grad_(True), gt * 0, planes, valid * 0)
    assert zero.item() == 0.0 and zero.requires_grad


def test_matching_stage_scores_the_volume_with_the_same_terms():
    """The matching stage's loss (pipeline.training.matching_stage: ground truth already on
    the volume's grid, a depth range) takes the two terms of L_v apart from the same function
    as the joint stages."""
    from afnet.loss import cost_volume_loss
    from pipeline.training import matching_stage as stage

    planes, gt, valid = _volume_case()
    wrong = torch.tensor([-50.0, -50.0, -50.0, 50.0, -50.0]).view(1, 5, 1, 1)
    l1, ce = stage.volume_loss(wrong, gt[:, :, 2::4, 2::4], torch.log(planes), 1.0, 80.0)
    assert l1.item() == pytest.approx(torch.log(torch.tensor(2.0)).item(), rel=1e-5)
    assert ce.item() == pytest.approx(100.0, rel=1e-4)
    assert (l1 + 0.1 * ce).item() == pytest.approx(cost_volume_loss(wrong, gt, planes, valid).item(), rel=1e-6)
    # Outside the depth range nothing counts.
    assert [t.item() for t in stage.volume_loss(wrong, gt[:, :, 2::4, 2::4], torch.log(planes), 5.0, 80.0)] == [0, 0]


def test_volume_weight_adds_the_volume_term():
    planes, gt, _ = _volume_case()
    cost = torch.tensor([-50.0, -50.0, -50.0, 50.0, -50.0]).view(1, 5, 1, 1)
    z = torch.full((1, 1, 4, 4), 4.0)
    r = DepthResult(z, z, z, z, z, z, z, z, cost=cost)
    plain = afnet_loss(r, gt)
    with_volume = afnet_loss(r, gt, volume_weight=2.0, plane_depths=planes)
    assert plain.volume is None
    assert with_volume.volume.item() == pytest.approx(torch.log(torch.tensor(2.0)).item() + 10, rel=1e-4)
    assert with_volume.total.item() == pytest.approx(plain.total.item() + 2 * with_volume.volume.item(), rel=1e-5)
    # Samples left out of the multi-view term (perturbed poses) are left out of it too.
    out = afnet_loss(r, gt, multi_samples=torch.tensor([False]), volume_weight=2.0, plane_depths=planes)
    assert out.volume.item() == 0.0
    with pytest.raises(InputShapeError, match="cost volume"):
        afnet_loss(DepthResult(z, z, z, z, z, z, z, z), gt, volume_weight=1.0, plane_depths=planes)


def test_cost_volume_loss_at_half_resolution_reads_the_cells_centres():
    """A cost volume at 1/2 (matching_scale 2) is scored at pixel (1, 1) of each 2x2 cell, as
    one at 1/4 is at pixel (2, 2) of each 4x4 cell; other sizes are refused."""
    from afnet.loss import cost_volume_loss

    planes, _, _ = _volume_case()
    gt = torch.zeros(1, 1, 4, 4)
    gt[0, 0, 1::2, 1::2] = torch.tensor([[1.0, 2.0], [4.0, 16.0]])  # planes 0, 1, 2, 4
    logits = torch.full((1, 5, 2, 2), -50.0)
    for (y, x), k in {(0, 0): 0, (0, 1): 1, (1, 0): 2, (1, 1): 4}.items():
        logits[0, k, y, x] = 50.0
    assert cost_volume_loss(logits, gt, planes, (gt > 0).float()).item() == pytest.approx(0.0, abs=1e-5)
    # One cell one plane off (16 m read as 8 m): a quarter of log 2 + 0.1 x a quarter of 100.
    logits[0, 4, 1, 1], logits[0, 3, 1, 1] = -50.0, 50.0
    assert cost_volume_loss(logits, gt, planes, (gt > 0).float()).item() == pytest.approx(
        0.25 * torch.log(torch.tensor(2.0)).item() + 0.1 * 25, rel=1e-4)
    with pytest.raises(InputShapeError, match="not 1/4 or 1/2"):
        cost_volume_loss(torch.zeros(1, 5, 3, 3), gt, planes, (gt > 0).float())
