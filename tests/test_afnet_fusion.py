"""Fusion of the two branches: the learned AF module and the parameter-free rule."""
from __future__ import annotations

import torch

from afnet.fusion import AdaptiveFusion, FusionInputs, PhotometricConsistency, RuleFusion
from afnet.geometry import warp_images

H, W = 32, 48
MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


def _K():
    return torch.tensor([[[40.0, 0, W / 2], [0, 40.0, H / 2], [0, 0, 1]]])


def test_warp_images_shifts_by_disparity():
    torch.manual_seed(0)
    src = torch.randn(1, 1, 3, H, W)
    depth = torch.full((1, 1, H, W), 10.0)
    T = torch.eye(4)[None, None].clone()
    T[0, 0, 0, 3] = -0.5  # 40 px * 0.5 m / 10 m = 2 px disparity
    warped, valid = warp_images(src, depth, _K(), T)
    assert warped.shape == (1, 1, 3, H, W) and valid.shape == (1, 1, 1, H, W)
    assert torch.allclose(warped[..., 2:], src[..., :-2], atol=1e-4)
    assert not valid[..., :2].any() and valid[..., 2:].all()


def _inputs(batch=2, requires_grad=False):
    torch.manual_seed(0)
    ref = torch.randn(batch, 3, H, W)
    x = FusionInputs(
        ref_image=ref,
        warped=torch.randn(batch, 2, 3, H, W),
        valid=torch.ones(batch, 2, 1, H, W, dtype=torch.bool),
        d_single=(torch.rand(batch, 1, H, W) * 20 + 5).requires_grad_(requires_grad),
        d_multi=(torch.rand(batch, 1, H, W) * 20 + 5).requires_grad_(requires_grad),
        M_single=torch.rand(batch, 1, H, W).requires_grad_(requires_grad),
        M_multi=torch.rand(batch, 1, H, W).requires_grad_(requires_grad),
    )
    return x


def test_af_module_shapes_and_gradients():
    af = AdaptiveFusion(num_views=3, hidden=16, min_depth=1.0, max_depth=60.0)
    x = _inputs(requires_grad=True)
    d_fuse, M_warp = af(x)
    assert d_fuse.shape == (2, 1, H, W) and M_warp.shape == (2, 1, H, W)
    assert ((M_warp >= 0) & (M_warp <= 1)).all()
    lo, hi = torch.minimum(x.d_single, x.d_multi), torch.maximum(x.d_single, x.d_multi)
    assert ((d_fuse >= lo - 1e-4) & (d_fuse <= hi + 1e-4)).all()
    (d_fuse.mean() + M_warp.mean()).backward()
    for name, p in af.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    for t in (x.d_single, x.d_multi, x.M_single, x.M_multi):
        assert t.grad is not None and t.grad.abs().sum() > 0


def test_rule_fusion_picks_the_better_branch():
    """Left half: the source agrees with the reference (multi-view right); right half: it does not."""
    torch.manual_seed(1)
    ref = torch.randn(1, 3, H, W)
    src = ref.clone()
    src[..., W // 2:] = torch.randn(1, 3, H, W - W // 2) * 2
    gt = torch.full((1, 1, H, W), 12.0)
    d_multi = gt.clone()
    d_multi[..., W // 2:] = 40.0  # multi-view wrong where photometry disagrees
    d_single = gt + 1.5  # single-view roughly right everywhere
    identity = torch.eye(4)[None, None]
    warped, valid = warp_images(src[:, None], d_multi, _K(), identity)
    M_multi = torch.full((1, 1, H, W), 0.8)  # the heads alone cannot tell the halves apart
    M_single = torch.full((1, 1, H, W), 0.7)
    rule = RuleFusion(PhotometricConsistency(MEAN, STD, scale=0.1))
    d_fuse, M_warp = rule(FusionInputs(ref, warped, valid, d_single, d_multi, M_single, M_multi))
    left, right = slice(0, W // 2 - 1), slice(W // 2 + 1, W)
    assert torch.equal(d_fuse[..., left], d_multi[..., left])
    assert torch.equal(d_fuse[..., right], d_single[..., right])
    assert M_warp[..., left].min() > 0.99 and M_warp[..., right].max() < 0.5
    err = lambda d: (d - gt).abs().mean()
    assert err(d_fuse) < min(err(d_single), err(d_multi))


def test_photometric_confidence_zero_without_valid_source():
    photometric = PhotometricConsistency(MEAN, STD, scale=0.1)
    ref = torch.randn(1, 3, H, W)
    valid = torch.zeros(1, 2, 1, H, W, dtype=torch.bool)
    M = photometric(ref, torch.zeros(1, 2, 3, H, W), valid)
    assert M.shape == (1, 1, H, W) and (M == 0).all()


def test_parallax_follows_baseline_and_vanishes_without_translation():
    """Shift of a pixel's match when its depth grows 10 %: f b / d * (1 - 1/1.1) for a sideways baseline."""
    from afnet.fusion import parallax

    depth = torch.full((1, 1, H, W), 10.0)
    T = torch.eye(4).repeat(1, 2, 1, 1)
    T[0, 0, 0, 3] = -0.5  # 0.5 m sideways
    T[0, 1, 0, 3] = -1.0  # 1 m sideways
    expected = 40.0 * 1.0 / 10.0 * (1 - 1 / 1.1)  # the larger baseline wins
    p = parallax(depth, _K(), T)
    inside = p[..., 8:]  # the left 4 px leave the 1 m source's image
    assert torch.allclose(torch.expm1(inside), torch.full_like(inside, expected), atol=1e-3)
    rotation_only = torch.eye(4).repeat(1, 2, 1, 1)
    c, s = torch.cos(torch.tensor(0.05)), torch.sin(torch.tensor(0.05))
    rotation_only[0, :, 0, 0], rotation_only[0, :, 0, 2] = c, s
    rotation_only[0, :, 2, 0], rotation_only[0, :, 2, 2] = -s, c
    assert torch.expm1(parallax(depth, _K(), rotation_only)).abs().max() < 1e-3


def test_guided_fusion_shapes_bounds_and_needs_context():
    import pytest

    from afnet.fusion import GuidedFusion
    from configs.model import ModelConfig

    config = ModelConfig(backbone="mobilenet_v2", fusion="guided", depth_feature_channels=8, num_views=3)
    fusion = GuidedFusion(config)
    x = _inputs(requires_grad=True)
    with pytest.raises(ValueError, match="K, T_src_ref"):
        fusion(x)
    T = torch.eye(4).repeat(2, 2, 1, 1)
    T[:, :, 0, 3] = -0.5
    x.K, x.T_src_ref = _K().repeat(2, 1, 1).double(), T.double()
    x.feat_single, x.feat_multi = torch.randn(2, 8, H // 4, W // 4), torch.randn(2, 8, H // 4, W // 4)
    d_fuse, M_warp = fusion(x)
    assert d_fuse.shape == (2, 1, H, W) and ((M_warp >= 0) & (M_warp <= 1)).all()
    lo, hi = torch.minimum(x.d_single, x.d_multi), torch.maximum(x.d_single, x.d_multi)
    assert ((d_fuse >= lo - 1e-4) & (d_fuse <= hi + 1e-4)).all()
    d_fuse.mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in fusion.parameters())


def test_guided_fusion_falls_back_on_single_view_without_a_baseline():
    # Identity poses (the benchmark's ID, a car standing still): matching resolves no
    # depth, so the fused depth is the single-view one exactly; a window whose second
    # sample has a 0.5 m baseline is blended as before.
    from afnet.fusion import GuidedFusion
    from configs.model import ModelConfig

    torch.manual_seed(0)
    config = ModelConfig(backbone="mobilenet_v2", fusion="guided", depth_feature_channels=8, num_views=3)
    fusion = GuidedFusion(config).eval()
    x = _inputs()
    T = torch.eye(4).repeat(2, 2, 1, 1)
    T[1, :, 0, 3] = -0.5
    T[0, 1, 0, 3] = 5e-4  # under a millimetre: still no baseline
    x.K, x.T_src_ref = _K().repeat(2, 1, 1).double(), T.double()
    x.feat_single, x.feat_multi = torch.randn(2, 8, H // 4, W // 4), torch.randn(2, 8, H // 4, W // 4)
    with torch.no_grad():
        d_fuse, _ = fusion(x)
    assert torch.equal(d_fuse[0], x.d_single[0])
    assert (d_fuse[1] - x.d_single[1]).abs().max() > 1e-3
