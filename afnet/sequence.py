"""Depth for every frame of a sequence, each frame's features computed once.

Frame t is the reference of its window and a source of its neighbours'
windows. The per-frame part of the network (backbone + matching feature,
`AFNet.encode`) depends on one image only, so `SequenceDepthEstimator` runs
it once per frame and keeps the last few frames' features in a small cache:
one backbone pass per frame instead of one per frame and window (three with
n = 3 views). It is the one windowed depth estimator, for frames known up front
(`estimate(t)`, random access) and for a stream (`run(frames)`); its outputs are
bit for bit those of encoding every window from scratch with `AFNet.forward`
(tests/per_window.py, the tests' reference).

Windows (DESIGN.md): reference t with sources t-1 and t+1; at the ends of a
sequence the nearest frames on one side (t = 0: 1, 2; t = last: last-2, last-1).
With more sources, the nearest frames, nearer first, ties to the earlier frame.

With a minimum baseline (configs.sources.SourceSelection.min_baseline, `select_sources`),
frames whose camera centre is closer than that to the reference's are skipped:
the sources are the nearest frames on each side that far away, so a car that
slows down or stands still keeps the parallax its cost volume needs. Where too
few frames are that far away, the farthest remaining frames fill the window.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from typing import Callable, Iterable, Iterator

import numpy as np
import torch

from afmap_core.errors import AfmapError, DataError
from afmap_core.geometry import bottom_centre_crop_box, crop_image, resize_image
from configs.sources import SourceSelection

from .features import FrameFeatures
from .model import AFNet, DepthResult, normalize_image
from .precision import inference_precision
from .pose_noise import perturb_extrinsics, setting_delta


#: How an image meets the network's size: scaled as a whole, or its bottom-centre box cut.
FITS = ("resize", "crop")


def window_indices(t: int, num_frames: float, num_sources: int = 2) -> list[int]:
    """Source frame indices (ascending) of reference ``t`` in a sequence of ``num_frames``.

    num_frames may be math.inf (a stream whose end is not known yet).
    """
    if num_frames < num_sources + 1:
        raise AfmapError(f"a sequence of {num_frames} frames is too short for windows of "
                         f"{num_sources + 1} frames (reference + {num_sources} sources)")
    if not 0 <= t < num_frames:
        raise AfmapError(f"reference frame {t} outside the sequence 0..{num_frames - 1}")
    chosen: list[int] = []
    d = 1
    while len(chosen) < num_sources:
        for j in (t - d, t + d):
            if 0 <= j < num_frames and len(chosen) < num_sources:
                chosen.append(j)
        d += 1
    return sorted(chosen)


def select_sources(t: int, centres, num_sources: int = 2, min_baseline: float = 0.0,
                   complete: bool = True, first: int = 0) -> tuple[list[int], bool]:
    """Source frames of reference ``t`` given the camera centres of known frames.

    centres: (F, 3) world positions (metres) of frames 0..F-1. With min_baseline 0
    this is `window_indices(t, F)`. Otherwise frames nearer than min_baseline to
    frame t are skipped, and sides alternate (previous first) as in
    window_indices; where fewer than num_sources frames qualify, the farthest
    other frames fill in. complete=False says that frames after F-1 may still
    come (a stream); frames before `first` are not candidates (a stream that
    has let them go).

    Returns (sorted sources, final): final is False when frames yet to come
    could change the choice (only possible with complete=False).
    """
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    n = len(c)
    if min_baseline <= 0 and first == 0:
        if not complete:
            chosen = window_indices(t, math.inf, num_sources)
            return chosen, chosen[-1] < n
        return window_indices(t, n, num_sources), True
    if complete and n < num_sources + 1:
        raise AfmapError(f"a sequence of {n} frames is too short for windows of "
                         f"{num_sources + 1} frames (reference + {num_sources} sources)")
    if not 0 <= t < n:
        raise AfmapError(f"reference frame {t} outside the known frames 0..{n - 1}")
    dist = np.linalg.norm(c - c[t], axis=1)
    far = dist >= min_baseline
    before = (first + np.flatnonzero(far[first:t])[::-1]).tolist()
    after = (t + 1 + np.flatnonzero(far[t + 1:])).tolist()
    chosen: list[int] = []
    final = True
    i = 0
    while len(chosen) < num_sources and (i < len(before) or i < len(after) or not complete):
        if i < len(before):
            chosen.append(before[i])
        if len(chosen) < num_sources:
            if i < len(after):
                chosen.append(after[i])
            elif not complete:
                final = False  # a later frame may still qualify on this side
                break
        i += 1
    if len(chosen) < num_sources:
        if not complete:
            final = False
        known = np.nan_to_num(dist, nan=-1.0)  # a frame without a pose comes last
        rest = sorted((j for j in range(first, n) if j != t and j not in chosen),
                      key=lambda j: (-known[j], abs(j - t), j))
        chosen += rest[:num_sources - len(chosen)]
    return sorted(chosen), final


def camera_centre(extrinsic) -> np.ndarray:
    """(3,) world position of a camera from its (4, 4) world-to-camera extrinsics."""
    if isinstance(extrinsic, torch.Tensor):
        extrinsic = extrinsic.detach().cpu().double().numpy()
    E = np.asarray(extrinsic, dtype=np.float64)
    R, tr = E[:3, :3], E[:3, 3]
    return -R.T @ tr


def reach_back(t: int, centres, num_sources: int, min_baseline: float, first: int = 0) -> int:
    """The earliest frame that the window of `t` or of a later reference can use when the
    camera keeps moving away from where it was: the num_sources-th nearest earlier frame
    at least min_baseline from frame t (or `first` while there are fewer)."""
    if min_baseline <= 0:
        return max(first, t - num_sources)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    dist = np.linalg.norm(c[first:t] - c[t], axis=1)
    far = first + np.flatnonzero(dist >= min_baseline)[::-1]
    return int(far[num_sources - 1]) if len(far) >= num_sources else first


class FeatureCache:
    """Per-frame network inputs and encoder features, kept while a window may use them.

    entries: t -> (image (3, H, W) normalised, extrinsics (4, 4) float64
    world-to-camera, FrameFeatures of `AFNet.encode`). `SequenceDepthEstimator` and
    `single_view_depth` keep their frames here.
    """

    def __init__(self, model: AFNet):
        self.model = model
        self.device = next(model.parameters()).device
        self.entries: OrderedDict[int, tuple] = OrderedDict()
        #: Frames encoded so far, and the most frames held at once.
        self.encode_calls = 0
        self.peak = 0

    def __contains__(self, t: int) -> bool:
        return t in self.entries

    def __len__(self) -> int:
        return len(self.entries)

    def add(self, t: int, image, extrinsic) -> None:
        """Encode frame t: image (3, H, W) normalised, extrinsic (4, 4) world-to-camera."""
        image = torch.as_tensor(image, dtype=torch.float32, device=self.device)
        extrinsic = torch.as_tensor(extrinsic, dtype=torch.float64, device=self.device)
        self.encode_calls += 1
        self.entries[t] = (image, extrinsic, self.model.encode(image[None]))
        self.peak = max(self.peak, len(self.entries))

    def drop_before(self, t: int) -> None:
        """Forget frames before t (a later window reaches back no further)."""
        for j in [j for j in self.entries if j < t]:
            del self.entries[j]

    def window(self, order: list[int]) -> tuple[torch.Tensor, torch.Tensor, list[FrameFeatures]]:
        """(images (1, N, 3, H, W), extrinsics (1, N, 4, 4), features) of frames `order`,
        reference first; a frame may repeat (the ID setting)."""
        views = [self.entries[j] for j in order]
        return (torch.stack([v[0] for v in views])[None], torch.stack([v[1] for v in views])[None],
                [v[2] for v in views])


class SequenceDepthEstimator:
    """AFNet depth of the frames of one sequence, each frame's features computed once.

    The one windowed depth estimator: the mapping run, the depth export, the experiments
    and the benchmarks use it.
    model: an AFNet in eval mode. Frames are camera images, (H0, W0) grey or (H0, W0, 3) RGB uint8 at their own size,
    with K_image (3, 3) their intrinsics and (4, 4) world-to-camera extrinsics; each is
    resized to the network's `size` (w, h) (default the model's) with K scaled to match,
    grey replicated to three channels, as the released code feeds them. `sources`
    (configs.sources.SourceSelection, `select_sources`) says which frames a window takes,
    by default the model's own (`AFNet.sources`: what its checkpoint was trained with).
    `precision` ("fp32", "bf16", "fp16"): the network under torch.autocast (afnet.precision).
    `fit` "crop": each image is not resized but cropped to `size`, bottom-aligned and
    horizontally centred (K's principal point shifted), as the released evaluation feeds
    KITTI's 375x1242 frames at 352x1216; the depth then covers that box of the image
    (`FITS`, afmap_core.geometry.bottom_centre_crop_box).

    Two ways in, one way through the network:

    - random access, `estimate(t)`, over frames 0..n_frames-1 known up front:
      image_of(t) gives frame t's image, E_of(t) its extrinsics (every frame's, to
      choose the sources). Any order of calls is correct; increasing t is what keeps
      the cache small, and a run that starts in the middle (a resumed run) still
      encodes each frame once.
    - streaming, `run(frames)`, over an iterable of (image, extrinsics) whose end is
      not known: yields (t, depth) in frame order, caching only the frames a pending
      window can still use.

    Each gives the depth of one frame as a `DepthResult` of (H, W) numpy arrays
    (`DepthResult.frame`). `encode_calls` and `peak_cached` count the frames encoded
    and the most held at once (since construction, or since the start of the last run).
    """

    def __init__(self, model: AFNet, n_frames: int | None = None,
                 image_of: Callable[[int], np.ndarray] | None = None, K_image=None,
                 E_of: Callable[[int], np.ndarray] | None = None, *,
                 size: tuple[int, int] | None = None, sources: SourceSelection | None = None,
                 precision: str = "fp32", fit: str = "resize"):
        if K_image is None:
            raise AfmapError("SequenceDepthEstimator needs K_image, the (3, 3) intrinsics of the images")
        self.model = model  # in eval mode: the caller's to set, as it is the caller's model
        self.cfg = model.config
        self.n = n_frames
        self.image_of = image_of
        self.E_of = E_of
        self.K_image = np.asarray(K_image, dtype=np.float64)[:3, :3]
        self.size = size or (self.cfg.width, self.cfg.height)
        self.sources = sources or model.sources
        self.num_sources = self.cfg.num_views - 1
        self.device = next(model.parameters()).device
        inference_precision(self.device, precision)  # an unknown one is an error here
        self.precision = precision
        if fit not in FITS:
            raise AfmapError(f"fit {fit!r}: expected one of {', '.join(FITS)}")
        self.fit = fit
        self.K = None  # (3, 3) at the network's size, set by the first frame
        self._cache = FeatureCache(model)
        self._centres = None

    @classmethod
    def for_camera(cls, model: AFNet, seq, cam: int, poses_w_cam0, *,
                   frames: list[int] | None = None,
                   image: Callable[[int], np.ndarray] | None = None,
                   size: tuple[int, int] | None = None,
                   sources: SourceSelection | None = None,
                   precision: str = "fp32", fit: str = "resize") -> "SequenceDepthEstimator":
        """The random-access estimator over camera `cam` of the sequence `seq` (anything with
        `calib.K(cam)`, `calib.T_w_cam(T_w_cam0, cam)`, `image(t, cam)` and a length, as
        `afmap_core`'s sequences and raw drives have): its frame i is the sequence's frame
        `frames[i]` (every frame when None), posed by `poses_w_cam0` ((N, 4, 4) T_w_cam0 of
        every sequence frame, indexed by the sequence's frame). `image(t)`: the sequence
        frame's image when the camera's own is not wanted (e.g. grey); `size` = (W, H)
        inference at another size than the network's; `precision` "fp32", "bf16" or "fp16"
        (afnet.precision: the network under torch.autocast)."""
        ids = list(range(len(seq))) if frames is None else list(frames)
        image = image or (lambda t: seq.image(t, cam))
        calib = seq.calib
        return cls(model, len(ids), lambda i: image(ids[i]), calib.K(cam),
                   lambda i: np.linalg.inv(calib.T_w_cam(poses_w_cam0[ids[i]], cam)),
                   size=size, sources=sources, precision=precision, fit=fit)

    @property
    def encode_calls(self) -> int:
        return self._cache.encode_calls

    @property
    def peak_cached(self) -> int:
        return self._cache.peak

    def network_image(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(uint8 image at the network size, its (3, 3) K) of a camera image: resized, or
        (fit "crop") its bottom-centre box of the network size."""
        if self.fit == "resize":
            return resize_image(image, self.K_image, self.size)
        H, W = image.shape[:2]
        box = bottom_centre_crop_box(W, H, *self.size)
        if box[2:] != tuple(self.size):
            raise DataError(f"fit 'crop' needs images of at least {self.size[0]}x{self.size[1]}; "
                            f"this one is {W}x{H} (use fit 'resize', or a smaller --size)")
        return crop_image(image, self.K_image, *box)

    def _add(self, t: int, image: np.ndarray, extrinsic) -> None:
        img, self.K = self.network_image(image)
        x = normalize_image(img, self.cfg.image_mean, self.cfg.image_std)
        with inference_precision(self.device, self.precision):
            self._cache.add(t, x, np.asarray(extrinsic, dtype=np.float64))

    def _depth(self, t: int, sources: list[int], setting: str = "0", sign: int = 1) -> DepthResult:
        """The window of reference t with `sources` (all cached) through the network."""
        return self._depths([(t, sources)], setting, sign)[0]

    def _depths(self, windows: list[tuple[int, list[int]]], setting: str = "0",
                sign: int = 1) -> list[DepthResult]:
        """The windows (reference, its sources; every frame cached) through the network in one
        call: B windows a batch of B (one window: the batch of one it always was)."""
        delta = setting_delta(setting)
        batch = []
        for t, sources in windows:
            order = [t] + sources
            if delta is None:  # ID: every source is the reference, with its pose
                order = [t] * len(order)
            batch.append(self._cache.window(order))
        images = torch.cat([b[0] for b in batch])
        E = torch.cat([b[1] for b in batch])
        features = [FrameFeatures.cat([b[2][n] for b in batch]) for n in range(len(batch[0][2]))]
        if delta:
            E = perturb_extrinsics(E, 1.0 + sign * delta)
        K4 = torch.eye(4, device=self.device)
        K4[:3, :3] = torch.as_tensor(self.K, dtype=torch.float32)
        with inference_precision(self.device, self.precision):
            r = self.model.forward_with_features(images, K4[None].expand(len(batch), 4, 4), E,
                                                 features)
        return [r.frame(i) for i in range(len(batch))]

    # ---- random access -------------------------------------------------------
    def centres(self) -> np.ndarray:
        """(n_frames, 3) camera centres in the world of every frame (from E_of)."""
        if self._centres is None:
            self._centres = np.stack([camera_centre(self.E_of(t)) for t in range(self.n)])
        return self._centres

    @torch.inference_mode()
    def estimate(self, t: int, setting: str = "0", sign: int = 1) -> DepthResult:
        """Depth of frame t. setting/sign: a pose-noise setting of the paper's
        benchmark (afnet.pose_noise: "0", "0.01", "0.025", "0.05", "ID") and the
        sample's half (+1: 1 + delta, -1: 1 - delta). Features are reused across
        settings: noise changes poses only, and ID reuses the reference's."""
        return self.estimate_batch([t], setting, sign)[0]

    @torch.inference_mode()
    def estimate_batch(self, ts: list[int], setting: str = "0", sign: int = 1) -> list[DepthResult]:
        """Depth of the frames `ts` (as `estimate`), their windows through the network as one
        batch: fewer, larger calls, which a GPU runs faster; on the CPU the same depth to
        float rounding (tests/test_afnet_sequence.py). Increasing `ts`, as `estimate`'s t,
        keep the cache small."""
        if self.n is None or self.image_of is None or self.E_of is None:
            raise AfmapError("estimate(t) needs n_frames, image_of and E_of; a stream goes through run()")
        if not ts:
            return []
        for t in ts:
            if not 0 <= t < self.n:
                raise DataError(f"frame {t} is outside the sequence 0..{self.n - 1}")
        centres = self.centres()
        S, b = self.num_sources, self.sources.min_baseline
        windows = [(t, select_sources(t, centres, S, b)[0]) for t in ts]
        for t, sources in windows:
            for j in [t] + sources:
                if j not in self._cache:
                    self._add(j, self.image_of(j), self.E_of(j))
        # Frames before this serve no later window while the camera moves on (a frame
        # dropped too early is encoded again).
        self._cache.drop_before(min(min(sources + [reach_back(t, centres, S, b)])
                                    for t, sources in windows))
        return self._depths(windows, setting, sign)

    # ---- streaming -----------------------------------------------------------
    @torch.inference_mode()
    def run(self, frames: Iterable) -> Iterator[tuple[int, DepthResult]]:
        """(t, depth of frame t) in frame order over `frames`, (image, extrinsics) pairs."""
        self._cache = FeatureCache(self.model)
        S, b = self.num_sources, self.sources.min_baseline
        buffer = np.empty((64, 3))  # camera centres of the frames read, grown by doubling
        next_ref = first = 0
        n = 0
        for image, extrinsic in frames:
            self._add(n, image, extrinsic)
            if n == len(buffer):
                buffer = np.concatenate((buffer, np.empty_like(buffer)))
            buffer[n] = camera_centre(extrinsic)
            n += 1
            centres = buffer[:n]
            while n >= S + 1 and next_ref < n:
                sources, final = select_sources(next_ref, centres, S, b, complete=False, first=first)
                if not final:
                    break
                yield next_ref, self._depth(next_ref, sources)
                next_ref += 1
                if next_ref < n:
                    first = reach_back(next_ref, centres, S, b, first)
                    self._cache.drop_before(first)
        if n == 0:
            return
        if n < S + 1:
            raise AfmapError(f"a sequence of {n} frames is too short for windows of {S + 1} frames")
        centres = buffer[:n]
        for t in range(next_ref, n):
            sources, _ = select_sources(t, centres, S, b, first=first)
            yield t, self._depth(t, sources)


def single_view_depth(model: AFNet, image: np.ndarray, K_image: np.ndarray,
                      size: tuple[int, int], precision: str = "fp32") -> tuple[np.ndarray, np.ndarray]:
    """((h, w) float32 single-view depth in metres, (h, w) its confidence M_single in
    [0, 1]) of one uint8 image (H, W) grey or (H, W, 3) RGB with intrinsics K_image
    (3, 3) at its size, resized to the network size `size` = (w, h).

    The window is the image alone, repeated as its own sources with its own pose (the
    ID setting), so nothing but this image reaches the network; its one encoding is
    shared by the window's views (`FeatureCache`). precision: "fp32", or the network under
    torch.autocast in "bf16" or "fp16" (afnet.precision).
    """
    img, K = resize_image(image, K_image, size)
    cfg = model.config
    device = next(model.parameters()).device
    with torch.inference_mode(), inference_precision(device, precision):
        cache = FeatureCache(model)
        cache.add(0, normalize_image(img, cfg.image_mean, cfg.image_std), np.eye(4))
        images, E, features = cache.window([0] * cfg.num_views)
        K4 = torch.eye(4, device=cache.device)
        K4[:3, :3] = torch.as_tensor(K, dtype=torch.float32)
        r = model.forward_with_features(images, K4[None], E, features)
        return (r.d_single[0, 0].float().cpu().numpy(), r.M_single[0, 0].float().cpu().numpy())
