"""The one synthetic cache (pipeline.data.synth_cache): a run's `synth:` spec and the
trainer's worlds name their entries by one rule and generate them under one lock."""
from __future__ import annotations

from pathlib import Path

import pytest

from afmap_core.locks import FolderLock, LockedError
from configs.synth import SynthConfig, WorldConfig
from pipeline.data.sequence_spec import open_sequence, parse_synth_spec
from pipeline.data.synth_cache import cache_root, cached_sequence, is_generated
from pipeline.training.training_data import synthetic_sequence


def test_entries_are_named_by_the_config():
    run = parse_synth_spec("synth:4300:100")
    assert cache_root(run, "c") == Path("c/seed4300_1241x376_f100_all")
    train = SynthConfig(seed=1000, frames=100, width=320, height=96, cameras=(2, 3), lidar=False)
    assert cache_root(train, "c") == Path("c/seed1000_320x96_f100")
    highway = train.model_copy(update={"world": WorldConfig(trees=0.0)})
    other = cache_root(highway, "c").name
    assert other.startswith("seed1000_320x96_f100_world") and other != "seed1000_320x96_f100"
    grey = train.model_copy(update={"cameras": (0,)})
    assert cache_root(grey, "c").name.startswith("seed1000_320x96_f100_sensors")
    assert cache_root(grey, "c") != cache_root(train, "c")


def test_the_trainer_and_a_run_wait_on_the_same_lock(tmp_path):
    cfg = SynthConfig(seed=3, frames=3, width=96, height=32, cameras=(2, 3), lidar=False)
    root = cache_root(cfg, tmp_path)
    with FolderLock(root.with_name(root.name + ".lock"), "the synthetic cache entry"):
        with pytest.raises(LockedError, match="synthetic cache entry"):
            synthetic_sequence(3, 3, (96, 32), tmp_path)      # the trainer's path
        spec_root = cache_root(parse_synth_spec("synth:3:3:96x32"), tmp_path)
        with FolderLock(spec_root.with_name(spec_root.name + ".lock"), "the synthetic cache entry"):
            with pytest.raises(LockedError, match="synthetic cache entry"):
                open_sequence("synth:3:3:96x32", cache_dir=tmp_path, progress=False)  # a run's
    assert not is_generated(root)
    seq = synthetic_sequence(3, 3, (96, 32), tmp_path)
    assert is_generated(root) and len(seq) == 3 and Path(seq.path).is_relative_to(root)
    # A finished entry is read without the lock (held here: no LockedError).
    with FolderLock(root.with_name(root.name + ".lock"), "the synthetic cache entry"):
        again = cached_sequence(cfg, tmp_path, progress=False)
    assert again.path == seq.path
