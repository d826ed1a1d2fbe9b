"""Sequence inference with per-frame feature reuse."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from afmap_core.errors import AfmapError
from afnet.model import AFNet
from afnet.sequence import SequenceDepthEstimator, window_indices
from afnet.synthetic import forward_motion_extrinsics, pinhole_intrinsics, tiny_config
from tests.per_window import run_per_window

H, W = 64, 128

FIELDS = ("d_fuse", "d_single", "d_multi", "M_single", "M_multi", "M_warp", "conf_single_raw", "conf_multi_raw")


def test_windows():
    assert [window_indices(t, 5) for t in range(5)] == [[1, 2], [0, 2], [1, 3], [2, 4], [2, 3]]
    assert window_indices(7, math.inf) == [6, 8]
    assert window_indices(0, 9, num_sources=4) == [1, 2, 3, 4]
    assert window_indices(4, 9, num_sources=4) == [2, 3, 5, 6]
    with pytest.raises(AfmapError, match="too short"):
        window_indices(0, 2)


def _images(n: int, seed: int = 0) -> list:
    g = torch.Generator().manual_seed(seed)
    return [torch.randint(0, 256, (H, W, 3), generator=g, dtype=torch.uint8).numpy() for _ in range(n)]


@pytest.mark.parametrize("backbone,matching_scale", [("mobilenet_v2", 4), ("convnext_tiny", 4),
                                                    ("mobilenet_v2", 2)])
def test_reuse_equals_per_window_with_one_backbone_pass_per_frame(backbone, matching_scale):
    # matching_scale 2: the cached matching feature is at 1/2 and built from the image too.
    torch.manual_seed(0)
    model = AFNet(tiny_config(backbone=backbone, matching_scale=matching_scale)).eval()
    images_seen = []
    model.backbone.register_forward_hook(lambda m, inp, out: images_seen.append(inp[0].shape[0]))
    E = forward_motion_extrinsics(6)
    images = _images(6)
    frames = [(images[i], E[i]) for i in range(6)]
    K = pinhole_intrinsics(H, W)[0][:3, :3].double().numpy()

    estimator = SequenceDepthEstimator(model, K_image=K)
    reused = list(estimator.run(iter(frames)))
    assert sum(images_seen) == 6 and estimator.encode_calls == 6
    assert estimator.peak_cached <= 4  # bounded: the window plus the frame just read

    images_seen.clear()
    per_window = list(run_per_window(model, frames, K))
    assert sum(images_seen) == 18

    assert [t for t, _ in reused] == list(range(6)) == [t for t, _ in per_window]
    for (t, a), (_, b) in zip(reused, per_window):
        b = b.frame(0)
        for name in FIELDS:
            err = np.abs(getattr(a, name) - getattr(b, name)).max()
            # Not bit for bit: forward() encodes a window's views as one batch, and a
            # convolution over a batch of three may sum in another order than over one.
            assert err <= 1e-5, f"frame {t} {name}: reuse differs from per-window by {err:.3g}"

    # Random access over the same frames is the same path through the network: bit for bit.
    random_access = SequenceDepthEstimator(model, 6, lambda t: images[t], K, lambda t: E[t].numpy())
    for t in (3, 0, 5, 1, 2, 4):
        a, b = random_access.estimate(t), dict(reused)[t]
        for name in FIELDS:
            assert np.array_equal(getattr(a, name), getattr(b, name)), f"frame {t} {name}"


@pytest.mark.parametrize("backbone", ["mobilenet_v2", "convnext_tiny"])
def test_batched_windows_equal_one_window_at_a_time(backbone):
    # estimate_batch: several references' windows through the network as one batch (afmap
    # eval --batch); the same depth as one window a call, to float rounding (a convolution
    # over a batch may sum in another order), each frame still encoded once.
    torch.manual_seed(0)
    model = AFNet(tiny_config(backbone=backbone)).eval()
    E = forward_motion_extrinsics(7)
    images = _images(7, seed=5)
    K = pinhole_intrinsics(H, W)[0][:3, :3].double().numpy()

    def estimator():
        return SequenceDepthEstimator(model, 7, lambda t: images[t], K, lambda t: E[t].numpy())

    one = estimator()
    single = [one.estimate(t) for t in range(7)]
    many = estimator()
    batched = many.estimate_batch([0, 1, 2]) + many.estimate_batch([3, 4, 5, 6])
    assert many.encode_calls == 7 and many.estimate_batch([]) == []
    for t, (a, b) in enumerate(zip(batched, single)):
        for name in FIELDS:
            err = np.abs(getattr(a, name) - getattr(b, name)).max()
            assert err <= 1e-5, f"frame {t} {name}: batched differs by {err:.3g}"
    # The pose-noise settings batch too (their poses perturbed per window).
    noisy = estimator().estimate_batch([2, 3], "0.05", -1)
    for t, a in zip((2, 3), noisy):
        b = estimator().estimate(t, "0.05", -1)
        assert np.abs(a.d_multi - b.d_multi).max() <= 1e-5
    with pytest.raises(AfmapError, match="outside the sequence"):
        estimator().estimate_batch([1, 7])


def test_too_short_sequence():
    model = AFNet(tiny_config()).eval()
    frames = [(im, torch.eye(4, dtype=torch.float64)) for im in _images(2)]
    K = pinhole_intrinsics(H, W)[0][:3, :3].numpy()
    with pytest.raises(AfmapError, match="too short"):
        list(SequenceDepthEstimator(model, K_image=K).run(frames))


class _Calib:
    """A two-camera rig: camera 2 sits 0.5 m to the right of camera 0."""

    def __init__(self, K):
        self._K = K
        self.T_cam2_cam0 = np.eye(4)
        self.T_cam2_cam0[0, 3] = -0.5

    def K(self, cam):
        return self._K

    def T_w_cam(self, T_w_cam0, cam):
        return T_w_cam0 @ np.linalg.inv(self.T_cam2_cam0 if cam == 2 else np.eye(4))


class _Sequence:
    def __init__(self, images, K):
        self.images, self.calib = images, _Calib(K)

    def __len__(self):
        return len(self.images)

    def image(self, t, cam):
        return self.images[t] if cam == 2 else 255 - self.images[t]


def test_for_camera_is_the_hand_built_estimator_over_a_subset_of_frames():
    # The one factory every stage uses: estimator frame i is sequence frame frames[i], posed
    # by the camera's own T_w_cam from the run's T_w_cam0, with the camera's own images.
    torch.manual_seed(0)
    model = AFNet(tiny_config()).eval()
    images = _images(8, seed=3)
    K = pinhole_intrinsics(H, W)[0][:3, :3].double().numpy()
    T_w_cam0 = np.linalg.inv(forward_motion_extrinsics(8).numpy())
    seq = _Sequence(images, K)
    frames = [1, 2, 4, 5, 7]
    T_w_cam2 = seq.calib.T_w_cam(T_w_cam0, 2)
    by_hand = SequenceDepthEstimator(model, len(frames), lambda i: images[frames[i]], K,
                                     lambda i: np.linalg.inv(T_w_cam2[frames[i]]))
    factory = SequenceDepthEstimator.for_camera(model, seq, 2, T_w_cam0, frames=frames)
    for i in (2, 0, 4):
        a, b = factory.estimate(i), by_hand.estimate(i)
        for name in FIELDS:
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-6, err_msg=name)
    # Camera 0's images (here the inverted ones) give another depth.
    other = SequenceDepthEstimator.for_camera(model, seq, 0, T_w_cam0, frames=frames).estimate(2)
    assert np.abs(other.d_fuse - factory.estimate(2).d_fuse).max() > 1e-3
    # depth(branch) reads the branch; an unknown name says which exist.
    r = factory.estimate(2)
    assert r.depth("multi") is r.d_multi and r.depth("fuse") is r.d_fuse
    with pytest.raises(ValueError, match="fuse, single, multi"):
        r.depth("stereo")
