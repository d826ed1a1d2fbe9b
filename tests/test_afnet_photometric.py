"""The self-supervised photometric term (afnet.photometric) on a generated world."""
from __future__ import annotations

import pytest
import torch

from afnet.photometric import photometric_loss, ssim


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    from configs.synth import SynthConfig
    from pipeline.data.synth import generate_sequence
    from pipeline.training.samples import WindowDataset, load_sequence

    seq = generate_sequence(SynthConfig(seed=21, frames=12, width=192, height=64, cameras=(2,),
                                        lidar=False, dynamic_masks=False),
                            tmp_path_factory.mktemp("photo"), "00", progress=False)
    ds = WindowDataset([load_sequence(seq, 2, (192, 64))], 2, 0.7)
    b = torch.utils.data.default_collate([ds[i] for i in (3, 6, 9)])
    b["images01"] = b.pop("images").float() / 255
    # The sky has no ground truth: put it at the far end, where it does not move.
    b["depth"] = torch.where(b["depth"] > 0, b["depth"], torch.full_like(b["depth"], 200.0))
    return b


def test_the_true_depth_rebuilds_the_reference_best(batch):
    """With metric poses the loss is lowest at the true depth: scaled by 0.7..1.4 it rebuilds
    the reference worse, the more so the farther off; a constant at its median worse still."""
    args = batch["images01"], batch["extrinsics"], batch["K"]
    loss = {s: float(photometric_loss(*args, batch["depth"] * s)) for s in (0.7, 0.8, 1.0, 1.25, 1.4)}
    assert min(loss, key=loss.get) == 1.0
    assert loss[0.7] > loss[0.8] > 1.03 * loss[1.0] and loss[1.4] > loss[1.25] > 1.03 * loss[1.0]
    flat = torch.full_like(batch["depth"], float(batch["depth"].median()))
    assert float(photometric_loss(*args, flat)) > 1.1 * loss[1.0]


def test_unselected_samples_and_a_still_camera_give_no_reconstruction_term(batch):
    depth = batch["depth"].clone().requires_grad_(True)
    args = batch["images01"], batch["extrinsics"], batch["K"]
    none = photometric_loss(*args, depth, torch.zeros(3, dtype=torch.bool))
    assert float(none.detach()) == 0.0
    none.backward()  # a gradient path, no NaN
    assert torch.equal(depth.grad, torch.zeros_like(depth))
    # Sources identical to the reference (a camera standing still): auto-masking leaves out
    # every pixel, so only the smoothness term is left.
    still_images = batch["images01"][:, :1].expand_as(batch["images01"]).contiguous()
    still_E = batch["extrinsics"][:, :1].expand_as(batch["extrinsics"]).contiguous()
    from afnet.photometric import SMOOTHNESS_WEIGHT, smoothness
    got = float(photometric_loss(still_images, still_E, batch["K"], batch["depth"]))
    want = SMOOTHNESS_WEIGHT * float(smoothness(batch["depth"], batch["images01"][:, 0]))
    assert got == pytest.approx(want, rel=1e-5)


def test_ssim_is_one_for_equal_images_and_lower_for_noise():
    x = torch.rand(2, 3, 16, 20)
    assert torch.allclose(ssim(x, x), torch.ones_like(x), atol=1e-4)
    assert float(ssim(x, (x + 0.3 * torch.randn_like(x)).clamp(0, 1)).mean()) < 0.7
