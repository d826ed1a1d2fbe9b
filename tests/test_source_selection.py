"""Source frames chosen by baseline (configs.sources.SourceSelection), in training and in use."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from afmap_core.errors import ConfigError
from afnet.model import AFNet
from afnet.sequence import SequenceDepthEstimator, camera_centre, select_sources, window_indices
from afnet.synthetic import pinhole_intrinsics, tiny_config
from configs.model import ModelConfig
from configs.sources import SourceSelection
from tests.per_window import run_per_window

H, W = 64, 128


def line(positions) -> np.ndarray:
    """(F, 3) camera centres along z at the given distances (metres)."""
    c = np.zeros((len(positions), 3))
    c[:, 2] = positions
    return c


def extrinsics_of(centres: np.ndarray) -> torch.Tensor:
    """(F, 4, 4) float64 world-to-camera of cameras looking along +z at `centres`."""
    E = torch.eye(4, dtype=torch.float64).repeat(len(centres), 1, 1)
    E[:, :3, 3] = -torch.as_tensor(centres)
    return E


# A car at 0.5 m/frame that stands still for frames 3..7 and drives on.
STOP = line([0.0, 0.5, 1.0, 1.5, 1.5, 1.5, 1.5, 1.5, 2.0, 2.5, 3.0, 3.5])


def test_no_baseline_is_the_adjacent_window():
    c = line(np.arange(9) * 0.3)
    for S in (2, 4):
        for t in range(9):
            assert select_sources(t, c, S, 0.0) == (window_indices(t, 9, S), True)


def test_sources_are_the_nearest_frames_far_enough_on_each_side():
    c = line(np.arange(9) * 0.3)
    assert select_sources(4, c, 2, 0.7)[0] == [1, 7]   # 0.9 m each way; 0.6 m is too near
    assert select_sources(0, c, 2, 0.7)[0] == [3, 4]   # at the start: the next side twice
    # Standing still: the frame before the stop and the first one 0.7 m beyond it.
    assert select_sources(5, STOP, 2, 0.7)[0] == [1, 9]
    # Every frame at the same place: the nearest frames fill in (nothing is far enough).
    assert select_sources(2, line([0.0] * 6), 2, 0.7)[0] == [1, 3]
    # Baselines are measured in 3D, not along the frame index.
    c3 = np.array([[0, 0, 0], [0.8, 0, 0], [0, 0, 0.1], [0, 0.75, 0], [0, 0, 0.2]], float)
    assert select_sources(2, c3, 2, 0.7)[0] == [1, 3]


def test_a_stream_waits_until_the_choice_is_final():
    # Frames 0..6 seen (the car stands at 1.5 m): no later frame is 0.7 m away yet.
    sources, final = select_sources(5, STOP[:7], 2, 0.7, complete=False)
    assert not final
    sources, final = select_sources(5, STOP[:10], 2, 0.7, complete=False)
    assert final and sources == select_sources(5, STOP, 2, 0.7)[0] == [1, 9]


def test_camera_centre_of_world_to_camera_extrinsics():
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)
    T_w_cam = np.eye(4)
    T_w_cam[:3, :3], T_w_cam[:3, 3] = R, [1.0, 2.0, 3.0]
    np.testing.assert_allclose(camera_centre(np.linalg.inv(T_w_cam)), [1.0, 2.0, 3.0], atol=1e-12)


def test_config_rejects_a_negative_baseline():
    with pytest.raises(ValueError, match="min_baseline"):
        SourceSelection(min_baseline=-1.0)
    with pytest.raises(ValueError, match="min_baseline"):
        SourceSelection(min_baseline=float("inf"))


def test_the_baseline_is_not_part_of_the_model_config():
    with pytest.raises(ConfigError, match="source_min_baseline is not part of the model: it is "
                                          "the sampling policy sources.min_baseline"):
        ModelConfig.from_dict({"source_min_baseline": 0.7}, source="x.yaml")
    assert "source_min_baseline" not in ModelConfig.model_fields


def test_a_checkpoint_keeps_its_source_selection(tmp_path):
    """Written now: the `sources` entry; written before SourceSelection: the stored model
    config's source_min_baseline, the same policy; a run's depth.sources overrides it."""
    import torch

    from afnet.checkpoint import FORMAT, FORMAT_VERSION, load_checkpoint, load_depth_model, save_checkpoint
    from configs.run import DepthStageConfig

    model = AFNet(tiny_config(), SourceSelection(min_baseline=0.7))
    save_checkpoint(model, tmp_path / "now.pt")
    assert load_checkpoint(tmp_path / "now.pt")[0].sources.min_baseline == 0.7
    old = {"format": FORMAT, "version": FORMAT_VERSION,
           "config": {**model.config.model_dump(mode="json"), "source_min_baseline": 0.7},
           "state_dict": model.state_dict(), "extra": {}}
    torch.save(old, tmp_path / "old.pt")
    loaded, _ = load_checkpoint(tmp_path / "old.pt")
    assert loaded.sources == SourceSelection(min_baseline=0.7) and loaded.config == model.config
    adjacent = load_depth_model(DepthStageConfig(checkpoint=str(tmp_path / "old.pt"),
                                                 sources={"min_baseline": 0.0}), torch.device("cpu"))
    assert adjacent.sources.min_baseline == 0.0
    switched = load_depth_model(DepthStageConfig(checkpoint=str(tmp_path / "old.pt"), fusion="rule"),
                                torch.device("cpu"))
    assert switched.config.fusion == "rule" and switched.sources.min_baseline == 0.7



def test_the_shipped_checkpoint_keeps_its_0_7_m_sources():
    from afnet.checkpoint import load_checkpoint
    from configs.run import SHIPPED_CHECKPOINT

    model, _ = load_checkpoint(SHIPPED_CHECKPOINT)  # written before SourceSelection
    assert model.sources == SourceSelection(min_baseline=0.7)


def _frames(n_frames: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randint(0, 256, (H, W, 3), generator=g, dtype=torch.uint8).numpy()
            for _ in range(n_frames)]


def test_streaming_and_random_access_equal_per_window_with_a_baseline():
    torch.manual_seed(0)
    model = AFNet(tiny_config(), SourceSelection(min_baseline=0.7)).eval()
    images = _frames(len(STOP))
    E = extrinsics_of(STOP)
    frames = [(images[i], E[i]) for i in range(len(STOP))]
    K = pinhole_intrinsics(H, W)[0][:3, :3].numpy().astype(np.float64)

    estimator = SequenceDepthEstimator(model, K_image=K)
    streamed = list(estimator.run(iter(frames)))
    per_window = list(run_per_window(model, frames, K))
    assert estimator.encode_calls == len(STOP)
    # Frames 0..9 while frame 5 waits for frame 9; 1 and 0 are its two nearest earlier
    # frames 0.7 m away, which a window at the end could use.
    assert estimator.peak_cached == 10
    # Random access over the same frames, as the mapping run uses it.
    stage = SequenceDepthEstimator(model, len(STOP), lambda t: images[t], K, lambda t: E[t].numpy())
    assert [t for t, _ in streamed] == list(range(len(STOP))) == [t for t, _ in per_window]
    for (t, a), (_, b) in zip(streamed, per_window):
        b = b.frame(0)
        for name in ("d_fuse", "d_multi", "M_warp"):
            err = np.abs(getattr(a, name) - getattr(b, name)).max()
            assert err <= 1e-5, f"frame {t} {name}: streaming differs from per-window by {err:.3g}"
        d = stage.estimate(t)
        for name in ("d_fuse", "d_single", "d_multi", "M_single", "M_multi", "M_warp"):
            assert np.array_equal(getattr(d, name), getattr(a, name)), \
                f"frame {t} {name}: random access differs from streaming"
    assert stage.encode_calls == len(STOP)

    # Same weights without the baseline: the standing frames get other sources, and
    # the moving frames at 0.5 m/frame too (adjacent frames are nearer than 0.7 m).
    adjacent_model = AFNet(tiny_config()).eval()
    adjacent_model.load_state_dict(model.state_dict())
    adjacent = dict(run_per_window(adjacent_model, frames, K))
    assert (adjacent[5].M_warp - per_window[5][1].M_warp).abs().max() > 1e-3


def test_streaming_cache_stays_bounded_while_the_car_moves():
    model = AFNet(tiny_config(), SourceSelection(min_baseline=0.7)).eval()
    c = line(np.arange(30) * 0.5)
    E = extrinsics_of(c)
    frames = [(np.zeros((H, W, 3), np.uint8), E[i]) for i in range(30)]
    estimator = SequenceDepthEstimator(model, K_image=pinhole_intrinsics(H, W)[0][:3, :3].numpy())
    assert [t for t, _ in estimator.run(iter(frames))] == list(range(30))
    # Reference t uses t-2 and t+2 and keeps t-3 (its second source 0.7 m back): six frames.
    assert estimator.peak_cached == 6


def test_training_windows_use_the_baseline():
    from pipeline.training.samples import LoadedSequence, WindowDataset

    n = len(STOP)
    T = np.linalg.inv(extrinsics_of(STOP).numpy())
    seq = LoadedSequence("stop", np.zeros((n, 8, 8, 3), np.uint8), np.ones((n, 8, 8), np.float32),
                         np.zeros((n, 8, 8), bool), np.eye(3), T)
    far = WindowDataset([seq], 2, min_baseline=0.7)[5]
    near = WindowDataset([seq], 2)[5]
    # The sample's extrinsics are those of frames 5, 1 and 9 (5, 4 and 6 without a baseline).
    z = lambda s: [round(float(camera_centre(e)[2]), 6) for e in s["extrinsics"].double().numpy()]
    assert z(far) == [1.5, 0.5, 2.5]
    assert z(near) == [1.5, 1.5, 1.5]
