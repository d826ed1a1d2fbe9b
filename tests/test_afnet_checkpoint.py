"""Importing the released AFNet checkpoint, and our own checkpoint format.

The released weights are stood in for by ../shared/reference/afnet_official:
fill_weights.py builds a state dict with exactly the released layout, and
reference_io.npz holds what the authors' code outputs with it. Tolerances are
the ones that reference states for a faithful import: depths 2e-3 m,
(log-)confidences 1e-4.
"""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from afmap_core.errors import CheckpointError
from afnet.checkpoint import (UNUSED_OFFICIAL_TENSORS, load_checkpoint, load_official_checkpoint,
                              official_key, save_checkpoint, unused_reason)
from afnet.model import AFNet
from configs.model import ModelConfig
from tests.conftest import SHARED

REFERENCE = SHARED / "reference" / "afnet_official"
RELEASED_PARAMETERS = 46_081_877


def _fill_weights():
    path = REFERENCE / "fill_weights.py"
    if not path.exists():
        pytest.skip(f"released-checkpoint reference not found: {path.resolve()} (needs ../shared beside the repo)")
    spec = importlib.util.spec_from_file_location("afnet_fill_weights", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def official_state():
    return _fill_weights().official_state_dict()


@pytest.fixture(scope="module")
def official_file(official_state, tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "model_kitti.pth"
    torch.save(official_state, path)
    return path


@pytest.fixture(scope="module")
def imported(official_file):
    return load_official_checkpoint(official_file, fusion="none")


@pytest.mark.parametrize("case", ["a", "b"])
def test_import_reproduces_released_outputs(imported, case):
    ref = np.load(REFERENCE / "reference_io.npz")
    images = torch.from_numpy(ref[f"{case}_images"])[None]
    K = torch.from_numpy(ref[f"{case}_K_full"])[None]
    E = torch.from_numpy(ref[f"{case}_extrinsics_world_to_cam"])[None]
    with torch.inference_mode():
        out = imported(images, K, E)
    for ours, theirs, tol in [("d_multi", "depth_pred", 2e-3), ("d_single", "depth_pred_2", 2e-3),
                              ("conf_multi_raw", "log_conf_pred", 1e-4), ("conf_single_raw", "log_conf_pred_2", 1e-4)]:
        expected = ref[f"{case}_{theirs}"]
        got = getattr(out, ours).numpy()
        assert got.shape == expected.shape, ours
        err = np.abs(got - expected).max()
        assert err < tol, f"{ours} vs released {theirs}: max error {err:.3g} >= {tol}"
    assert torch.allclose(imported.depth_anchors, torch.from_numpy(ref["depth_expectation_anchor"]))


def test_pose_changes_matter(imported):
    # The reference weights make multi-view depth sensitive to poses; make sure the
    # import test above would notice a pose mix-up.
    ref = np.load(REFERENCE / "reference_io.npz")
    images = torch.from_numpy(ref["a_images"])[None]
    K = torch.from_numpy(ref["a_K_full"])[None]
    E = torch.from_numpy(ref["a_extrinsics_world_to_cam"])[None]
    swapped = E[:, [0, 2, 1]]
    with torch.inference_mode():
        d_inverted = imported(images, K, torch.linalg.inv(E)).d_multi.numpy()
        d_swapped = imported(images, K, swapped).d_multi.numpy()
    assert np.abs(d_inverted - ref["a_depth_pred"]).max() > 0.1
    assert np.abs(d_swapped - ref["a_depth_pred"]).max() > 0.1


def test_every_released_tensor_is_used_or_listed(official_state):
    model = AFNet(ModelConfig(fusion="none"))
    mapped = {official_key(k) for k in model.state_dict()}
    unused = [k for k in official_state if k not in mapped]
    assert all(unused_reason(k) is not None for k in unused), [k for k in unused if unused_reason(k) is None]
    # Each listed entry names real tensors (no stale list entries).
    for prefix, _ in UNUSED_OFFICIAL_TENSORS:
        assert any(k.startswith(prefix) for k in unused), prefix
    # 182 duplicated backbone tensors, its norm + head (4), conv_up_2 and conv_up_3 (13 each).
    assert len(unused) == 182 + 4 + 13 + 13
    assert mapped <= set(official_state)


def test_parameter_count_matches_release(official_state):
    """Our model's parameters plus the released-but-unused ones (counted once) = the release's 46,081,877."""
    model = AFNet(ModelConfig(fusion="none"))
    ours = sum(p.numel() for p in model.parameters())
    mapped = {official_key(k) for k in model.state_dict()}
    buffers = ("running_mean", "running_var", "num_batches_tracked")
    unused_params = sum(v.numel() for k, v in official_state.items()
                        if k not in mapped and not k.startswith("base_model.") and not k.endswith(buffers))
    assert ours + unused_params == RELEASED_PARAMETERS
    assert ours == 45_250_379


def test_missing_tensor_named(official_state, tmp_path):
    state = dict(official_state)
    del state["depth_regressor_2.3.weight"]
    torch.save(state, tmp_path / "m.pth")
    with pytest.raises(CheckpointError, match="depth_regressor_2.3.weight"):
        load_official_checkpoint(tmp_path / "m.pth")


def test_extra_tensor_named(official_state, tmp_path):
    state = dict(official_state)
    state["pose_net.fc.weight"] = torch.zeros(3)
    torch.save(state, tmp_path / "m.pth")
    with pytest.raises(CheckpointError, match="pose_net.fc.weight"):
        load_official_checkpoint(tmp_path / "m.pth")


def test_wrong_shape_named(official_state, tmp_path):
    state = dict(official_state)
    state["conv_up.7.weight"] = torch.zeros(2, 16, 1, 1)
    torch.save(state, tmp_path / "m.pth")
    with pytest.raises(CheckpointError, match=r"conv_up\.7\.weight|upsampler\.layers\.7\.weight"):
        load_official_checkpoint(tmp_path / "m.pth")


def test_duplicate_backbone_must_agree(official_state, tmp_path):
    state = dict(official_state)
    state["base_model.stages.0.0.gamma"] = state["base_model.stages.0.0.gamma"] + 1
    torch.save(state, tmp_path / "m.pth")
    with pytest.raises(CheckpointError, match="base_model.stages.0.0.gamma"):
        load_official_checkpoint(tmp_path / "m.pth")


class _NotWeights:
    """An arbitrary object: loading it would need unpickling code."""


def test_pickled_code_refused(tmp_path):
    torch.save({"x": _NotWeights()}, tmp_path / "evil.pth")
    with pytest.raises(CheckpointError, match="weights-only"):
        load_official_checkpoint(tmp_path / "evil.pth")
    with pytest.raises(CheckpointError, match="not found"):
        load_official_checkpoint(tmp_path / "absent.pth")


def test_own_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    config = ModelConfig(backbone="mobilenet_v2", fusion="af", num_depth_bins=16, num_anchors=32,
                         head_channels=32, depth_feature_channels=32, height=64, width=128)
    model = AFNet(config).eval()
    save_checkpoint(model, tmp_path / "ours.pt", extra={"epoch": 3})
    loaded, extra = load_checkpoint(tmp_path / "ours.pt")
    assert loaded.config == config and extra == {"epoch": 3}
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k
    # A tensor of the wrong shape in our own format is named too.
    payload = torch.load(tmp_path / "ours.pt", weights_only=True)
    payload["state_dict"]["fusion.blend.0.weight"] = torch.zeros(1)
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="fusion.blend.0.weight"):
        load_checkpoint(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="load_official_checkpoint"):
        torch.save({"a": torch.zeros(1)}, tmp_path / "plain.pt")
        load_checkpoint(tmp_path / "plain.pt")


def test_inverse_depth_planes_round_trip_and_older_checkpoints_stay_log(tmp_path):
    from afnet.cost_volume import inverse_depth_bins, log_depth_bins

    config = ModelConfig(backbone="mobilenet_v2", fusion="af", num_depth_bins=16, num_anchors=32,
                         head_channels=32, depth_feature_channels=32, height=64, width=128,
                         max_depth=80.0, depth_planes="inverse")
    save_checkpoint(AFNet(config).eval(), tmp_path / "inverse.pt")
    loaded, _ = load_checkpoint(tmp_path / "inverse.pt")
    assert loaded.config.depth_planes == "inverse"
    assert torch.equal(loaded.cost_volume.depths, inverse_depth_bins(1.0, 80.0, 16))
    # A checkpoint written before the option (no depth_planes in its config) is log-spaced.
    payload = torch.load(tmp_path / "inverse.pt", weights_only=True)
    key = next(k for k, v in payload.items() if isinstance(v, dict) and "depth_planes" in v)
    del payload[key]["depth_planes"]
    torch.save(payload, tmp_path / "older.pt")
    older, _ = load_checkpoint(tmp_path / "older.pt")
    assert torch.equal(older.cost_volume.depths, log_depth_bins(1.0, 80.0, 16))



def test_half_resolution_matching_round_trip_and_older_checkpoints_stay_at_a_quarter(tmp_path):
    from afnet.synthetic import tiny_config

    model = AFNet(tiny_config(matching_scale=2)).eval()
    save_checkpoint(model, tmp_path / "half.pt")
    loaded, _ = load_checkpoint(tmp_path / "half.pt")
    assert loaded.config.matching_scale == 2
    for (name, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), name
    # A checkpoint written before the option (no matching_scale in its config, no stem) is 1/4.
    save_checkpoint(AFNet(tiny_config()).eval(), tmp_path / "quarter.pt")
    payload = torch.load(tmp_path / "quarter.pt", weights_only=True)
    key = next(k for k, v in payload.items() if isinstance(v, dict) and "matching_scale" in v)
    del payload[key]["matching_scale"]
    torch.save(payload, tmp_path / "older.pt")
    older, _ = load_checkpoint(tmp_path / "older.pt")
    assert older.config.matching_scale == 4 and not hasattr(older.matching, "stem")

def test_import_with_the_kitti_depth_range(official_file, imported):
    """The released weights import into a model whose depth range reaches 80 m (the
    KITTI protocol's cap): same weights, anchors and cost-volume planes over 1..80 m."""
    from configs.model import ModelConfig

    wide = load_official_checkpoint(official_file, ModelConfig(max_depth=80.0, fusion="none"))
    assert float(wide.depth_anchors[-1]) == pytest.approx(80.0)
    assert float(wide.cost_volume.depths[-1]) == pytest.approx(80.0)
    assert float(imported.depth_anchors[-1]) == pytest.approx(60.0)
    theirs = imported.state_dict()
    for k, v in wide.state_dict().items():
        if k != "depth_anchors":
            torch.testing.assert_close(v, theirs[k], rtol=0, atol=0, msg=k)
