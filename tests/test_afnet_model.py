"""AFNet forward: output contract, training-mode gradients, input checks, image normalisation."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from afmap_core.errors import AfmapError, PoseError
from afnet.loss import afnet_loss
from afnet.model import AFNet, DepthResult, normalize_image
from afnet.synthetic import forward_motion_extrinsics, pinhole_intrinsics, tiny_config
from afnet.validation import InputShapeError
from configs.model import ModelConfig

H, W = 64, 128


def _inputs(batch=2, views=3):
    torch.manual_seed(0)
    images = torch.randn(batch, views, 3, H, W)
    E = forward_motion_extrinsics(views).expand(batch, views, 4, 4).clone()
    return images, pinhole_intrinsics(H, W, batch), E


@pytest.mark.parametrize("fusion", ["af", "rule", "none"])
def test_depth_result_contract(fusion):
    model = AFNet(tiny_config(fusion=fusion)).eval()
    images, K, E = _inputs()
    with torch.inference_mode():
        out = model(images, K, E)
    assert isinstance(out, DepthResult)
    for name in ("d_fuse", "d_single", "d_multi", "M_single", "M_multi", "M_warp"):
        t = getattr(out, name)
        assert t.shape == (2, 1, H, W) and t.dtype == torch.float32, name
        assert torch.isfinite(t).all(), name
    for name in ("M_single", "M_multi", "M_warp"):
        t = getattr(out, name)
        assert (t >= 0).all() and (t <= 1).all(), name
    if fusion == "none":
        assert torch.equal(out.d_fuse, out.d_multi)
    else:
        lo = torch.minimum(out.d_single, out.d_multi) - 1e-4
        hi = torch.maximum(out.d_single, out.d_multi) + 1e-4
        assert ((out.d_fuse >= lo) & (out.d_fuse <= hi)).all()


def test_training_step_reaches_every_part():
    model = AFNet(tiny_config()).train()
    images, K, E = _inputs()
    out = model(images, K, E)
    gt = torch.rand(2, 1, H, W) * 30 + 2
    afnet_loss(out, gt).total.backward()
    for prefix in ("backbone.", "matching.", "cost_volume.", "cost_pyramid.", "multi_branch.", "single_branch.",
                   "upsampler.", "fusion."):
        grads = [p.grad for n, p in model.named_parameters() if n.startswith(prefix)]
        assert grads and all(g is not None for g in grads), prefix
        assert sum(float(g.abs().sum()) for g in grads) > 0, prefix


def test_mobilenet_parameter_count():
    """MobileNetV2 AFNet at the released widths: 10.97 M parameters (paper: 13.9 M).

    The release has no MobileNetV2 AFNet, so its exact layout is unknown. Ours taps
    MobileNetV2 at 24/32/96/1280 channels (1/4..1/32) and sizes every other layer
    from those widths as the ConvNeXt model does from 96/192/384/768. Counting as
    the released ConvNeXt figure does (unused modules included) adds the MobileNet
    classifier (1.28 M) and two unused upsamplers (0.05 M): 12.3 M; the remaining
    1.6 M is an unreleased choice of the authors' (e.g. wider pyramid or decoder).
    """
    model = AFNet(ModelConfig(backbone="mobilenet_v2", fusion="none"))
    assert sum(p.numel() for p in model.parameters()) == 10_973_163
    with_af = AFNet(ModelConfig(backbone="mobilenet_v2", fusion="af"))
    assert sum(p.numel() for p in with_af.parameters()) - 10_973_163 == 2_338  # the AF module (two 2-layer conv stacks)


def test_wrong_image_size_names_the_multiple():
    model = AFNet(tiny_config()).eval()
    images, K, E = _inputs()
    with pytest.raises(InputShapeError, match=r"60x128.*multiple of 32.*64x128"):
        model(images[..., :60, :], K, E)
    with pytest.raises(InputShapeError, match=r"\(B, N, 3, H, W\)"):
        model(images[:, :, :1], K, E)
    with pytest.raises(InputShapeError, match="num_views = 3"):
        model(images[:, :2], K, E[:, :2])


def test_bad_poses_raise_pose_error():
    model = AFNet(tiny_config(fusion="rule")).eval()
    images, K, E = _inputs()
    with pytest.raises(PoseError, match="one pose per image"):
        model(images, K, E[:1])
    singular = E.clone()
    singular[1, 2, :3, :3] = 0
    with pytest.raises(PoseError, match=r"extrinsics\[1, 2\].*singular"):
        model(images, K, singular)
    nan = E.clone()
    nan[0, 1, 0, 3] = float("nan")
    with pytest.raises(PoseError, match=r"extrinsics\[0, 1\].*NaN"):
        model(images, K, nan)
    with pytest.raises(InputShapeError, match="K has batch 1"):
        model(images, K[:1], E)
    assert issubclass(InputShapeError, AfmapError)


def test_normalize_image_grey_and_rgb():
    grey = np.full((4, 6), 255, dtype=np.uint8)
    x = normalize_image(grey)
    assert x.shape == (3, 4, 6) and x.dtype == torch.float32
    expected = (1.0 - torch.tensor([0.485, 0.456, 0.406])) / torch.tensor([0.229, 0.224, 0.225])
    assert torch.allclose(x[:, 0, 0], expected)
    rgb = np.zeros((4, 6, 3), dtype=np.uint8)
    rgb[..., 1] = 51
    y = normalize_image(rgb)
    assert torch.allclose(y[1], torch.full((4, 6), (0.2 - 0.456) / 0.224))
    assert torch.equal(normalize_image(grey[:, :, None]), x)
    with pytest.raises(InputShapeError, match="uint8"):
        normalize_image(grey.astype(np.float32))


@pytest.mark.parametrize("exchange", ["both", "into_multi"])
def test_single_view_depth_depends_on_the_poses_only_through_the_exchange(exchange):
    """exchange "into_multi": the single-view depth is the same whatever the sources' poses
    (and images); with the release's two-way exchange it moves with them."""
    torch.manual_seed(0)
    model = AFNet(tiny_config(fusion="none", exchange=exchange)).eval()
    images, K, E = _inputs(batch=1)
    E_far = E.clone()
    E_far[:, 1:, 2, 3] *= 3.0           # the sources three times as far
    other_sources = images.clone()
    other_sources[:, 1:] = torch.randn_like(other_sources[:, 1:])
    with torch.inference_mode():
        base = model(images, K, E)
        far = model(images, K, E_far)
        other = model(other_sources, K, E)
    assert not torch.equal(base.d_multi, far.d_multi)  # the multi-view branch matches
    if exchange == "into_multi":
        assert torch.equal(base.d_single, far.d_single)
        assert torch.equal(base.d_single, other.d_single)
    else:
        assert not torch.equal(base.d_single, far.d_single)


def test_matching_at_half_resolution():
    """matching_scale 2: the matching feature and the cost volume at H/2 x W/2, the decoder's
    inputs pooled to 1/4, every output at input size, and the stem reached by the loss."""
    from afnet.cost_volume import plane_depths
    from afnet.loss import cost_volume_loss

    model = AFNet(tiny_config(matching_scale=2)).train()
    images, K, E = _inputs()
    feats = model.encode(images[:, 0])
    assert feats.matching.shape[-2:] == (H // 2, W // 2)
    assert feats.pyramid[0].shape[-2:] == (H // 4, W // 4)  # the backbone as before
    out = model(images, K, E)
    assert out.cost.shape == (2, model.config.num_depth_bins, H // 2, W // 2)
    for name in ("d_fuse", "d_single", "d_multi"):
        assert getattr(out, name).shape == (2, 1, H, W), name
    gt = torch.rand(2, 1, H, W) * 30 + 2
    planes = plane_depths(model.config.min_depth, model.config.max_depth, model.config.num_depth_bins)
    (afnet_loss(out, gt).total + cost_volume_loss(out.cost, gt, planes, torch.ones_like(gt))).backward()
    for prefix in ("matching.stem.", "matching.up_0.", "matching.conv_half.", "cost_volume."):
        grads = [p.grad for n, p in model.named_parameters() if n.startswith(prefix)]
        assert grads and all(g is not None and float(g.abs().sum()) > 0 for g in grads), prefix
    # The release's 1/4 model has no such part, and its feature is at 1/4.
    quarter = AFNet(tiny_config())
    assert not any(n.startswith("matching.stem.") for n, _ in quarter.named_parameters())
    assert quarter.encode(images[:, 0]).matching.shape[-2:] == (H // 4, W // 4)


def test_matching_scale_must_be_four_or_two():
    with pytest.raises(ValueError, match="matching_scale"):
        tiny_config(matching_scale=8)
