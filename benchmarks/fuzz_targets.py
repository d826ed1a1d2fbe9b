"""What the parser fuzzing feeds each parser, and how it calls it: `PARSERS`, name ->
(hypothesis strategy, check), shared by tests/test_fuzz_parsers.py (2000 derandomised
examples each, in CI) and benchmarks/fuzz_parsers.py (100k each, once).

Each parser gets inputs near its format (the right tokens in the wrong numbers,
NaN, huge or odd numbers, comments, stray keys) and arbitrary bytes. A check may
return (many generated inputs are valid) or raise an AfmapError subclass; anything
else is what the fuzzing looks for. Checks write their input to a file of one
temporary folder, as the readers take paths.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import yaml
from hypothesis import strategies as st

from afmap_core.errors import AfmapError

# ------------------------------------------------------------------ strategies
_words = st.sampled_from(["nan", "NaN", "inf", "-inf", "1e309", "-0", "0x10", "1_0", "abc",
                          "#", ",", ":", "P0:", "Tr:", "TRACKED", "LOST", "²", "١٢", "\t",
                          "1,2", "--", "e5", ".", "+", "None", "true"])
# A fixed pool of numbers in every spelling the readers meet (drawing from it is much
# cheaper than generating floats, which keeps 2000 examples per parser within seconds).
_NUMBERS = ["0", "1", "-1", "0.5", "1e-3", "7.215377e+02", "-3.797842e+02", "1.0", "100",
            "2.573699e-16", "-1.2e+30", "3.4e38", "1e-320", "0.0", "-0.0", "12", "0.999999",
            "4.485728e+01", "6.0e1", "180", "-90", "89.999", "1241", "376", "2", "5e2",
            "0.1", "0.2", "1.5", "1e10"]
_number = st.one_of(st.sampled_from(_NUMBERS), st.floats(allow_nan=True,
                                                         allow_infinity=True).map(repr))
_token = st.one_of(st.sampled_from(_NUMBERS), st.sampled_from(_NUMBERS), st.sampled_from(_NUMBERS),
                   _words, _number, st.text(max_size=3))


def _line(n_min: int, n_max: int, prefix=st.just("")):
    return st.tuples(prefix, st.lists(_token, min_size=n_min, max_size=n_max)).map(
        lambda p: (p[0] + " " if p[0] else "") + " ".join(p[1]))


def _file(line, max_lines: int = 6):
    text = st.lists(st.one_of(line, line, line, st.text(max_size=30), st.just("")),
                    max_size=max_lines).map(lambda ls: "\n".join(ls).encode("utf-8", "surrogatepass"))
    return st.one_of(text, text, text, st.binary(max_size=200))


_calib_key = st.sampled_from(["P0:", "P1:", "P2:", "P3:", "Tr:", "P4:", "P9:", "R0_rect:",
                              "X", "P0", ":", "p0:", "Tr_velo_to_cam:"])
CALIB = _file(_line(10, 14, _calib_key))
POSES = _file(_line(10, 14))
TUM = _file(st.one_of(_line(6, 10), st.just("# timestamp tx ty tz qx qy qz qw")))
TIMES = _file(_line(0, 2), max_lines=8)
STATUS = _file(st.one_of(_line(1, 3), st.tuples(st.integers(-2, 8), st.sampled_from(
    ["TRACKED", "RECOVERED", "INTERPOLATED", "LOST", "lost", "X"])).map(
    lambda p: f"{p[0]} {p[1]}"), st.just("# source: gt")))
OXTS = _file(_line(25, 32), max_lines=3)
VELODYNE = st.one_of(
    st.binary(max_size=256),
    st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), max_size=64).map(
        lambda v: np.asarray(v, dtype=np.float32).tobytes()))
_spec_part = st.one_of(st.integers(-5, 10**13).map(str), st.sampled_from(
    ["", "0x0", "160x48", "1241x376", "0", "-5", "x", "10X10", "1e3", " 7", "٣", "160x", "x48",
     "99999999x2"]), st.text(max_size=5))
SYNTH_SPECS = st.one_of(
    st.lists(_spec_part, min_size=0, max_size=4).map(lambda ps: ":".join(["synth", *ps])),
    st.text(max_size=20).map(lambda s: "synth:" + s))
_set_key = st.one_of(st.sampled_from(
    ["tsdf.voxel_size", "depth.threads", "depth.camera", "record.enabled", "first_frame",
     "last_frame", "poses", "depth", "depth.checkpoint_format", "evaluation.protocol", "x.y",
     "", ".", "tsdf..voxel_size", "record.map_every", "depth.fusion", "poses.deskew"]),
    st.text(max_size=8))
_set_value = st.one_of(_token, st.sampled_from(
    ["[1, 2", "{a: 1}", "{", "!!python/object:os.system", "*a", "&a [1]", "'", "0.05",
     "-1", "[]", "null", "- a\n- b"]))
SETTINGS_ARGS = st.lists(st.one_of(st.tuples(_set_key, _set_value).map(lambda kv: "=".join(kv)),
                                   st.text(max_size=10)), max_size=4)
_yaml_leaf = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                       st.floats(allow_nan=True), st.text(max_size=6), _words)
_yaml_key = st.one_of(st.sampled_from(
    ["poses", "depth", "tsdf", "evaluation", "record", "first_frame", "last_frame", "threads",
     "voxel_size", "checkpoint", "seed", "frames", "width", "height", "fps", "cameras",
     "backbone", "fusion", "optim", "data", "steps", "lr", "world", "scanner"]), st.text(max_size=5))
_yaml_tree = st.recursive(_yaml_leaf, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(_yaml_key, inner, max_size=4)), max_leaves=12)
CONFIG_TEXT = st.one_of(
    st.dictionaries(_yaml_key, _yaml_tree, max_size=5).map(lambda d: yaml.safe_dump(d).encode()),
    _file(st.text(max_size=30)),
    st.sampled_from([b"a: [1", b"!!python/object/apply:os.system ['true']", b"- 1\n- 2",
                     b"depth: 3\ndepth:\n  threads: 2", b"\xff\xfe", b"{}{}", b": :"]))


# ------------------------------------------------------------------ checks
def _write(data: bytes, name: str) -> Path:
    path = Path(_DIR.name) / name
    path.write_bytes(data)
    return path


_DIR = tempfile.TemporaryDirectory(prefix="afmap-fuzz-")


def check_calib(data: bytes) -> None:
    from afmap_core.calibration import read_calib
    read_calib(_write(data, "calib.txt"))


def check_poses(data: bytes) -> None:
    """The ground-truth reader, and the same text as a `file:PATH` KITTI trajectory."""
    from afmap_core.kitti_io import read_poses
    from slam_adapters.trajectory import read_kitti, sniff_format
    path = _write(data, "poses.txt")
    try:
        read_poses(path)
    except AfmapError:
        pass
    if sniff_format(path) == "kitti":
        read_kitti(path)


def check_tum(data: bytes) -> None:
    from slam_adapters.trajectory import read_tum, sniff_format
    path = _write(data, "traj.tum")
    sniff_format(path)
    read_tum(path)


def check_status(data: bytes) -> None:
    from slam_adapters.trajectory import read_status, read_status_header
    path = _write(data, "poses.status.txt")
    read_status_header(path)
    read_status(path)


def check_times(data: bytes) -> None:
    from afmap_core.kitti_io import read_times
    read_times(_write(data, "times.txt"))


def check_velodyne(data: bytes) -> None:
    from afmap_core.kitti_io import read_scan
    read_scan(_write(data, "000000.bin"))


def check_oxts(data: bytes) -> None:
    from afmap_core import kitti_raw
    kitti_raw.read_oxts_file(_write(data, "0000000000.txt"))


def check_synth_spec(spec: str) -> None:
    from pipeline.data.sequence_spec import parse_synth_spec
    parse_synth_spec(spec)


def check_set_overrides(pairs: list[str]) -> None:
    from pipeline.cli.common import run_config
    # As afmap run hands the --set pairs over (the command line has no say in their text).
    run_config(config=None, settings=pairs, poses_config=None)


def check_configs(data: bytes) -> None:
    """The same YAML as each kind of config file: run, synth, train, model."""
    from configs.model import ModelConfig
    from configs.run import RunConfig
    from configs.loading import load
    from configs.synth import SynthConfig
    from configs.train import TrainConfig
    path = _write(data, "config.yaml")
    for cls in (RunConfig, SynthConfig, TrainConfig, ModelConfig):
        try:
            load(cls, path)
        except AfmapError:
            pass


#: name -> (strategy, check): what tests/test_fuzz_parsers.py and benchmarks/fuzz_parsers.py run.
PARSERS = {
    "calib": (CALIB, check_calib),
    "poses_kitti": (POSES, check_poses),
    "trajectory_tum": (TUM, check_tum),
    "pose_status": (STATUS, check_status),
    "times": (TIMES, check_times),
    "velodyne": (VELODYNE, check_velodyne),
    "oxts": (OXTS, check_oxts),
    "synth_spec": (SYNTH_SPECS, check_synth_spec),
    "set_overrides": (SETTINGS_ARGS, check_set_overrides),
    "configs": (CONFIG_TEXT, check_configs),
}

