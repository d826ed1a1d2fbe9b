"""The data of a training run: a TrainConfig's `data` section -> `TrainingData`.

`prepare_training_data(cfg)` generates (or reads from the cache) the synthetic worlds,
opens the KITTI sequences and real drives, runs their pose sources, and loads every
sequence at the model's size (`samples.load_sequence`). The order is fixed, so the same
config and seeds give the same samples in the same order:

    synthetic   per world (`world`, then each of `extra_worlds`), per train seed (in the
                extra worlds those of `extra_world_seeds` when given), per camera (2 and
                3 when the config's camera is one of them): training;
                per val seed, the config's camera only: validation
    kitti       the train sequences (training), the val sequences (validation)
    real        per drive its train frames (training, `repeat` times each) and its
                val frames (`real_val`, scored but never trained on); a drive may be
                a pack of itself (real_drive_pack: where the drive is not)
    split       per drive of the split file its frames (training), per drive of its
                val_file (validation): `split_data`, read frame by frame

`Trainer` trains on it; the probes in scripts/ take it as the trainer does.
"""
from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from afmap_core.errors import DataError
from afmap_core.geometry import resize_image
from afmap_core.kitti import KittiSequence
from afmap_core.threads import cpu_threads, set_cpu_threads
from configs.model import ModelConfig
from configs.sources import SourceSelection
from configs.synth import SynthConfig, WorldConfig
from configs.train import ColourReference, RealDriveData, TrainConfig
from pipeline.data.sequence_spec import open_sequence
from pipeline.data.synth_cache import cached_sequence
from pipeline.training.appearance import colour_statistics
from pipeline.training.engine import DistInfo
from pipeline.training.real_drive_pack import is_pack, read_real_pack
from pipeline.training.samples import LoadedSequence, WindowDataset, load_sequence
from pipeline.training.split_data import split_sequences
from slam_adapters import get_pose_source


@dataclass
class TrainingData:
    """train: the training windows. val: the validation sequences (synthetic, KITTI).
    real_val: the held-back frames of the real drives (their own validation, real_*).
    colour_reference: (R, 6) colour statistics of the appearance randomisation's real
    frames (appearance.colour_statistics), None without them."""

    train: WindowDataset
    val: list[LoadedSequence]
    real_val: list[LoadedSequence] = field(default_factory=list)
    colour_reference: np.ndarray | None = None


def synthetic_sequence(seed: int, frames: int, size: tuple[int, int], cache_dir: Path,
                       cameras=(2, 3), progress: bool = False,
                       world: WorldConfig | None = None) -> KittiSequence:
    """The generator's sequence for `seed` at `size` = (W, H), generated once into the cache
    (pipeline.data.synth_cache; a world other than the default gets its own folder)."""

    w, h = size
    cfg = SynthConfig(seed=seed, frames=frames, width=w, height=h, cameras=tuple(cameras),
                      lidar=False, world=world or WorldConfig())
    return cached_sequence(cfg, cache_dir, progress=progress)


def synthetic_worlds(cfg: TrainConfig) -> list[tuple[int, WorldConfig, str]]:
    """(seed, world, "train" or "val") of every synthetic sequence of `cfg`, in the order of
    the module docstring (empty without a synthetic section)."""
    s = cfg.data.synthetic
    if s is None:
        return []
    extra_seeds = s.train_seeds if s.extra_world_seeds is None else s.extra_world_seeds
    return ([(seed, s.world, "train") for seed in s.train_seeds]
            + [(seed, w, "train") for w in s.extra_worlds for seed in extra_seeds]
            + [(seed, s.world, "val") for seed in s.val_seeds])


def _generate_world(args) -> str:
    seed, frames, size, cache_dir, world = args
    return str(synthetic_sequence(seed, frames, size, Path(cache_dir), world=world).path)


def generate_worlds(cfg: TrainConfig, jobs: int) -> int:
    """Generate the synthetic sequences of `cfg` missing from its cache with `jobs` processes
    at once (each entry's lock keeps two processes off one entry) -> how many entries.
    What `prepare_training_data` then reads is the same as if it had generated them itself."""
    s = cfg.data.synthetic
    worlds = synthetic_worlds(cfg)
    if not worlds:
        return 0
    size = cfg.data_size()
    todo = []
    for seed, world, _ in worlds:  # a seed both trained and validated on is one entry
        job = (seed, s.frames, size, s.cache_dir, world)
        if job not in todo:
            todo.append(job)
    if jobs <= 1:
        for job in todo:
            _generate_world(job)
        return len(todo)
    jobs = min(jobs, len(todo))
    # Each process renders with its share of the cores (afmap_core.threads), not all of them.
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"),
                             initializer=set_cpu_threads,
                             initargs=(max(1, cpu_threads() // jobs),)) as pool:
        list(pool.map(_generate_world, todo))
    return len(todo)


def load_real_drive(drive: RealDriveData, size: tuple[int, int]) -> LoadedSequence:
    """A real drive at the training size `size` = (W, H) with LiDAR ground truth (none with
    supervision 'photometric') and its pose source's poses (every frame;
    `drive.train_frames` and `val_frames` cut it). A `path` that names a pack
    (pipeline.training.real_drive_pack) is read back instead: the same arrays."""

    if is_pack(drive.path):
        return read_real_pack(drive.path, size, drive=drive)
    seq = open_sequence(drive.path, progress=False)
    poses = None
    if drive.poses != "gt":
        poses = get_pose_source(drive.poses, **drive.pose_options).estimate(seq).poses
    gt = "none" if drive.supervision == "photometric" else "lidar"
    return load_sequence(seq, drive.camera, size, poses, ground_truth=gt)


def colour_reference(refs: list[ColourReference], size: tuple[int, int]) -> np.ndarray | None:
    """(R, 6) colour statistics (per-channel mean, deviation in [0, 1]) of the frames of
    `refs` at `size` = (W, H): their images only, no depth, poses or LiDAR."""
    if not refs:
        return None
    stats = []
    for ref in refs:
        if is_pack(ref.path):  # the drive's frames as training read them: the same images
            images = read_real_pack(ref.path, size, camera=ref.camera).images
            if ref.frames[1] > len(images):
                raise DataError(f"colour_reference frames {list(ref.frames)} reach past the "
                                f"{len(images)} frames of the pack", ref.path)
            stats.append(colour_statistics(images[ref.frames[0]:ref.frames[1]]))
            continue
        seq = open_sequence(ref.path, progress=False)
        seq.require_camera(ref.camera)
        if ref.frames[1] > len(seq):
            raise DataError(f"colour_reference frames {list(ref.frames)} reach past the "
                            f"{len(seq)} frames of the sequence", seq.path)
        imgs = []
        for i in range(*ref.frames):
            img = seq.image(i, ref.camera)
            if img.ndim == 2:
                img = np.repeat(img[..., None], 3, axis=2)
            imgs.append(resize_image(img, seq.calib.K(ref.camera), size)[0])
        stats.append(colour_statistics(np.stack(imgs)))
    return np.concatenate(stats)


def windows(sequences: list[LoadedSequence], model_cfg: ModelConfig, sources: SourceSelection,
            repeats: list[int] | None = None) -> WindowDataset:
    """The (reference, sources) windows of `sequences` for a model of `model_cfg` (its
    view count) with its sources chosen by `sources`, as training and validation take them."""
    return WindowDataset(sequences, model_cfg.num_views - 1, sources.min_baseline, repeats)


def prepare_training_data(cfg: TrainConfig, dist: DistInfo | None = None,
                          progress: bool = False) -> TrainingData:
    """The training windows and validation sequences of `cfg.data` at the size of
    `cfg`'s model (TrainConfig.data_size: the matching stage may take another), in the
    order of this module's docstring.

    dist: the process group of a torchrun run (default one process): rank 0 generates
    the synthetic worlds that are missing from the cache, the other ranks then read them.
    progress: the generator's progress bar (shown on rank 0 only).
    """
    dist = dist or DistInfo()
    model_cfg = cfg.model_config_resolved()
    size = cfg.data_size()
    d = cfg.data
    train, val = [], []
    if d.synthetic is not None:
        s = d.synthetic
        for rank_pass in ((0,) if dist.world == 1 else (0, 1)):
            if dist.main == (rank_pass == 0):
                for seed, world, role in synthetic_worlds(cfg):
                    out = train if role == "train" else val
                    seq = synthetic_sequence(seed, s.frames, size, Path(s.cache_dir),
                                             progress=progress and dist.main, world=world)
                    for cam in (2, 3) if d.camera in (2, 3) else (d.camera,):
                        if out is val and cam != d.camera:
                            continue
                        out.append(load_sequence(seq, cam, size))
            if dist.world > 1:
                torch.distributed.barrier()
    if d.kitti is not None:
        k = d.kitti
        for names, out in ((k.train_sequences, train), (k.val_sequences, val)):
            for name in names:
                seq = KittiSequence.from_root(k.root, name)
                poses = None
                if k.poses != "gt":
                    poses = get_pose_source(k.poses).estimate(seq).poses
                out.append(load_sequence(seq, d.camera, size, poses, ground_truth="lidar"))
    if d.split is not None:
        train += split_sequences(d.split, d.split.file, size)
        if d.split.val_file is not None:
            val += split_sequences(d.split, d.split.val_file, size)
    repeats = [1] * len(train)
    real_val = []
    for drive in d.real:
        loaded = load_real_drive(drive, size)
        train.append(loaded.frames(*drive.train_frames))
        repeats.append(drive.repeat)
        if drive.val_frames is not None:
            real_val.append(loaded.frames(*drive.val_frames))
    return TrainingData(windows(train, model_cfg, cfg.sources, repeats), val, real_val,
                        colour_reference(cfg.augment.appearance.colour_reference, size))
