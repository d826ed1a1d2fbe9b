"""Plane-sweep cost volume: hypotheses, warping geometry, variance."""
from __future__ import annotations

import math

import torch

from afnet.cost_volume import (CostVolume, inverse_depth_bins, log_depth_bins, masked_variance, plane_depths,
                               plane_sweep_grid, variance_volume, warp_to_planes)
from afnet.loss import nearest_plane


def _K(f=20.0, cx=16.0, cy=8.0):
    return torch.tensor([[[f, 0, cx], [0, f, cy], [0, 0, 1.0]]])


def test_log_depth_bins():
    d = log_depth_bins(1.0, 60.0, 96)
    assert d.shape == (96,) and d.dtype == torch.float32
    assert math.isclose(d[0].item(), 1.0) and math.isclose(d[-1].item(), 60.0, rel_tol=1e-6)
    ratios = d[1:] / d[:-1]
    assert torch.allclose(ratios, ratios[0].expand_as(ratios), rtol=1e-5)  # uniform in log space


def test_inverse_depth_bins_step_the_parallax_evenly():
    d = inverse_depth_bins(1.0, 80.0, 48)
    assert d.shape == (48,) and d.dtype == torch.float32
    assert math.isclose(d[0].item(), 1.0, rel_tol=1e-6) and math.isclose(d[-1].item(), 80.0, rel_tol=1e-5)
    assert (d[1:] > d[:-1]).all()
    # A sideways baseline b at focal f: disparity f b / d changes by the same pixels per plane.
    f, b = 46.0, 0.7
    disparity = f * b / d.double()
    steps = disparity[:-1] - disparity[1:]
    assert torch.allclose(steps, steps[0].expand_as(steps), rtol=1e-4)
    assert math.isclose(steps[0].item(), f * b * (1 - 1 / 80) / 47, rel_tol=1e-4)
    # Against log planes over the same range: finer near (the first step), coarser far.
    log = log_depth_bins(1.0, 80.0, 48)
    assert d[1] - d[0] < log[1] - log[0] and d[-1] - d[-2] > log[-1] - log[-2]
    assert torch.equal(plane_depths(1.0, 80.0, 48, "inverse"), d)
    assert torch.equal(plane_depths(1.0, 80.0, 48), log)


def test_nearest_plane_as_before_on_log_planes_and_nearest_on_inverse_planes():
    torch.manual_seed(0)
    log_gt = torch.empty(5000).uniform_(math.log(0.5), math.log(100.0))
    log_bins = torch.log(log_depth_bins(1.0, 80.0, 48))
    step = float(log_bins[1] - log_bins[0])
    before = ((log_gt - log_bins[0]) / step).round().clamp(0, 47).long()
    assert torch.equal(nearest_plane(log_gt, log_bins), before)
    inv_bins = torch.log(inverse_depth_bins(1.0, 80.0, 48))
    brute = (log_gt[:, None] - inv_bins[None]).abs().argmin(1)
    assert torch.equal(nearest_plane(log_gt, inv_bins), brute)


def test_identity_pose_samples_the_same_pixel():
    torch.manual_seed(0)
    feat = torch.randn(1, 4, 16, 32)
    K = _K()
    grid = plane_sweep_grid(torch.eye(4)[None], K, torch.linalg.inv(K), log_depth_bins(1, 60, 5), 16, 32)
    warped = warp_to_planes(feat, grid)
    # The border rows / columns land on normalised coordinate +-1 up to rounding, and the
    # release zeroes anything past +-1: compare the interior.
    inner = (..., slice(1, -1), slice(1, -1))
    assert torch.allclose(warped[inner], feat.unsqueeze(2).expand_as(warped)[inner], atol=1e-5)
    assert variance_volume(feat.unsqueeze(2), [warped])[inner].abs().max() < 1e-5


def test_translation_matches_at_the_true_depth_only():
    """A source 2 px of disparity away at depth d0: variance vanishes on plane d0 only."""
    torch.manual_seed(0)
    depths = log_depth_bins(1.0, 60.0, 24)
    d0 = depths[10].item()
    f = 20.0
    baseline = 2.0 * d0 / f
    T = torch.eye(4)[None]
    T[0, 0, 3] = -baseline  # source camera sits at +baseline along x
    ref = torch.randn(1, 4, 16, 32)
    src = torch.zeros_like(ref)
    src[..., :-2] = ref[..., 2:]  # ref pixel u appears at u - 2 in the source
    K = _K(f)
    grid = plane_sweep_grid(T, K, torch.linalg.inv(K), depths, 16, 32)
    var = variance_volume(ref.unsqueeze(2), [warp_to_planes(src, grid)])  # (1, 4, D, 16, 32)
    cost = var[..., 1:-1, 3:-1].mean(dim=(0, 1, 3, 4))  # away from the image borders
    assert cost[10] < 1e-5
    assert cost.argmin().item() == 10 and (cost[[9, 11]] > 0.05).all()


def test_out_of_image_samples_are_zero_not_border():
    K = _K()
    T = torch.eye(4)[None]
    T[0, 0, 3] = 100.0  # pushes every point far out of the source image
    grid = plane_sweep_grid(T, K, torch.linalg.inv(K), log_depth_bins(1, 60, 3), 16, 32)
    assert (grid == 2).any()
    assert warp_to_planes(torch.ones(1, 2, 16, 32), grid).abs().max() == 0


def test_cost_volume_contract():
    torch.manual_seed(0)
    cv = CostVolume(feature_channels=4, hidden_channels=2, min_depth=1, max_depth=60, num_planes=8)
    ref = torch.randn(2, 4, 16, 32)
    sources = torch.randn(2, 2, 4, 16, 32)
    T = torch.eye(4, dtype=torch.float64).expand(2, 2, 4, 4).clone()
    T[:, 1, 2, 3] = 0.5
    out = cv(ref, sources, T, _K().double().expand(2, 3, 3))
    assert out.shape == (2, 8, 16, 32)


def test_small_volume_reduce_is_the_same_convolution():
    """The h/w swap used for small volumes computes exactly the module's convolution."""
    torch.manual_seed(0)
    cv = CostVolume(feature_channels=4, hidden_channels=2, min_depth=1, max_depth=60, num_planes=6)
    volume = torch.randn(1, 4, 6, 8, 20)
    assert torch.allclose(cv._reduce(volume), cv.reduce(volume), atol=1e-5)


def test_training_and_inference_paths_agree():
    """The in-place variance (no autograd) equals the differentiable one."""
    torch.manual_seed(0)
    cv = CostVolume(feature_channels=4, hidden_channels=2, min_depth=1, max_depth=60, num_planes=10)
    ref = torch.randn(1, 4, 16, 32)
    sources = torch.randn(1, 2, 4, 16, 32)
    T = torch.eye(4, dtype=torch.float64).expand(1, 2, 4, 4).clone()
    T[:, 0, 0, 3], T[:, 1, 2, 3] = 0.3, -0.6
    K = torch.tensor([[[20.0, 0, 16], [0, 20.0, 8], [0, 0, 1]]], dtype=torch.float64)
    with torch.no_grad():
        fast = cv(ref, sources, T, K)
    slow = cv(ref.requires_grad_(), sources, T, K)
    slow.sum().backward()
    assert ref.grad is not None and ref.grad.abs().sum() > 0
    assert torch.allclose(fast, slow, atol=1e-5)


def test_inverse_planes_match_at_their_own_depth():
    """As test_translation_matches_at_the_true_depth_only, on inverse-depth planes."""
    torch.manual_seed(0)
    cv = CostVolume(feature_channels=4, hidden_channels=2, min_depth=1, max_depth=80, num_planes=24,
                    spacing="inverse")
    depths = cv.depths
    assert torch.equal(depths, inverse_depth_bins(1.0, 80.0, 24))
    d0, f = depths[6].item(), 20.0
    T = torch.eye(4)[None]
    T[0, 0, 3] = -2.0 * d0 / f
    ref = torch.randn(1, 4, 16, 32)
    src = torch.zeros_like(ref)
    src[..., :-2] = ref[..., 2:]
    K = _K(f)
    grid = plane_sweep_grid(T, K, torch.linalg.inv(K), depths, 16, 32)
    var = variance_volume(ref.unsqueeze(2), [warp_to_planes(src, grid)])
    cost = var[..., 1:-1, 3:-1].mean(dim=(0, 1, 3, 4))
    assert cost.argmin().item() == 6 and cost[6] < 1e-5


def test_masked_variance_takes_only_the_sources_that_see_the_point():
    torch.manual_seed(0)
    ref = torch.randn(1, 1, 3, 4, 5)          # channels-last (B, 1, h, w, C)
    a, b = torch.randn(1, 6, 3, 4, 5), torch.randn(1, 6, 3, 4, 5)
    both = torch.full((1, 6, 3, 4, 1), 2.0)
    assert torch.allclose(masked_variance(ref, [a, b], both), variance_volume(ref, [a, b]), atol=1e-6)
    # b does not see the point (a zero sample there): the variance of ref and a alone.
    one = torch.full((1, 6, 3, 4, 1), 1.0)
    pair = torch.stack([ref.expand_as(a), a]).var(0, unbiased=False)
    assert torch.allclose(masked_variance(ref, [a, torch.zeros_like(b)], one), pair, atol=1e-6)
    # No source sees it: the release's value (ref against two zeros), not a perfect match.
    none = torch.zeros((1, 6, 3, 4, 1))
    blind = masked_variance(ref, [torch.zeros_like(a)] * 2, none)
    assert torch.allclose(blind, variance_volume(ref, [torch.zeros_like(a)] * 2).expand_as(blind), atol=1e-6)


def test_masked_volume_is_the_release_where_every_source_sees_and_differs_where_one_does_not():
    torch.manual_seed(0)
    kw = dict(feature_channels=4, hidden_channels=2, min_depth=1, max_depth=60, num_planes=8)
    release, masked = CostVolume(**kw), CostVolume(**kw, visibility="masked")
    masked.load_state_dict(release.state_dict())
    ref, sources = torch.randn(1, 4, 16, 32), torch.randn(1, 2, 4, 16, 32)
    K = _K().double()
    T = torch.eye(4, dtype=torch.float64).expand(1, 2, 4, 4).clone()
    with torch.no_grad():  # identity poses: every sample inside every view
        assert torch.allclose(masked(ref, sources, T, K), release(ref, sources, T, K), atol=1e-5)
        T[:, 1, 2, 3] = -3.0  # the second source 3 m ahead: near planes leave its view
        a, b = masked(ref, sources, T, K), release(ref, sources, T, K)
    assert not torch.allclose(a, b, atol=1e-3)
    # The gradient path gives the same as the no-grad one.
    g = masked(ref.requires_grad_(), sources, T, K)
    g.sum().backward()
    assert torch.allclose(g.detach(), a, atol=1e-5) and ref.grad.abs().sum() > 0
