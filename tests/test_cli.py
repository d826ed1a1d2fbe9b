"""One command line: the same config options and flag names on every `afmap` command, and one
way to load a config (configs.loading.load)."""
from __future__ import annotations

import json

import pytest
import yaml

from afmap_core.errors import ConfigError
from configs.loading import load
from configs.model import ModelConfig
from configs.noise_bench import NoiseBenchConfig
from configs.poses import MonoOrbConfig
from configs.run import RunConfig
from configs.synth import SynthConfig
from configs.train import TrainConfig
from pipeline.cli import build_command, main, parse

#: Each command with a config: the least line it needs, and its config model.
CONFIG_COMMANDS = {
    "run": (["--sequence", "x", "--out", "o"], RunConfig),
    "depth": (["--sequence", "x", "--out", "o"], RunConfig),
    "eval": (["--split", "s.txt", "--data-root", "d", "--out", "o"], RunConfig),
    "table": (["--sequences", "x", "--out", "o"], RunConfig),
    "batch": (["--sequences", "x", "--out", "o"], RunConfig),
    "noise-bench": (["--sequences", "x", "--out", "o"], NoiseBenchConfig),
    "demo": ([], RunConfig),
    "synth": ([], SynthConfig),
    "train": ([], TrainConfig),
    "poses": (["--poses", "orb-mono", "--sequence", "x", "--out", "o.txt"], MonoOrbConfig),
}
#: The commands that show progress bars, and those that take a pose source.
PROGRESS_COMMANDS = sorted(CONFIG_COMMANDS)
POSE_COMMANDS = ["run", "depth", "eval", "table", "batch", "demo", "poses"]


def _printed_config(capsys, command: str, extra: list[str]) -> str:
    line, _ = CONFIG_COMMANDS[command]
    assert main([command, *line, *extra, "--print-config"]) == 0
    return capsys.readouterr().out


def test_every_command_is_there_and_the_config_ones_are_listed():
    names = set(build_command().commands)
    assert names == set(CONFIG_COMMANDS) | {"info", "view"}


@pytest.mark.parametrize("command", sorted(CONFIG_COMMANDS))
def test_print_config_prints_yaml_that_loads_back_with_config(command, capsys, tmp_path):
    """--print-config prints the effective config as YAML; --config of that file prints the
    same again, and the file loads into the command's model."""
    text = _printed_config(capsys, command, [])
    path = tmp_path / "effective.yaml"
    path.write_text(text)
    model = CONFIG_COMMANDS[command][1]
    cfg = load(model, path)
    assert cfg.model_dump(mode="json") == yaml.safe_load(text)
    assert _printed_config(capsys, command, ["--config", str(path)]) == text


@pytest.mark.parametrize("command, key, value", [
    ("run", "tsdf.voxel_size", 0.07), ("depth", "first_frame", 3), ("table", "tsdf.trunc_voxels", 5),
    ("batch", "record.map_every", 7), ("noise-bench", "depth.device", "cpu"),
    ("demo", "last_frame", 9), ("synth", "world.trees", 0.25), ("train", "optim.steps", 11),
    ("poses", "depth_scale.min_points", 9)])
def test_set_means_the_same_on_every_command(command, key, value, capsys):
    data = yaml.safe_load(_printed_config(capsys, command, ["--set", f"{key}={value}"]))
    node = data
    for part in key.split("."):
        node = node[part]
    assert node == value


def test_set_takes_several_values_after_one_flag(capsys):
    data = yaml.safe_load(_printed_config(capsys, "run", ["--set", "first_frame=2",
                                                          "last_frame=5", "--fusion", "rule"]))
    assert (data["first_frame"], data["last_frame"], data["depth"]["fusion"]) == (2, 5, "rule")


@pytest.mark.parametrize("command", PROGRESS_COMMANDS)
def test_quiet_is_accepted_by_every_command_with_progress(command, capsys):
    assert _printed_config(capsys, command, ["--quiet"])


@pytest.mark.parametrize("command", POSE_COMMANDS)
def test_poses_is_accepted_by_every_command_with_a_pose_source(command, capsys):
    line, _ = CONFIG_COMMANDS[command]
    line = [a for a in line if a not in ("--poses", "orb-mono")]
    assert main([command, *line, "--poses", "kiss-icp", "--print-config"]) == 0
    data = yaml.safe_load(capsys.readouterr().out)
    if command in ("run", "depth", "eval", "demo"):
        assert data["poses"] == "kiss-icp"
    elif command == "poses":
        assert "max_range_m" in data       # kiss-icp's options


def test_commands_over_many_sequences_take_several_after_one_flag():
    for command in ("table", "batch", "noise-bench"):
        for flag in ("--sequences", "--sequence"):
            _, job = parse([command, flag, "a", "b", "--out", "o", "--set", "seed=1", "every=2"])
            assert job.params["sequences"] == ["a", "b"]
            assert job.params["settings"] == ["seed=1", "every=2"]
    _, job = parse(["table", "--sequences", "a", "--poses", "gt", "kiss-icp", "--out", "o"])
    assert job.params["poses"] == ["gt", "kiss-icp"]


def test_an_unknown_pose_source_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--sequence", "x", "--out", "o", "--poses", "orb-tri"])
    assert exc.value.code == 2
    assert "gt|orb-stereo|orb-mono|kiss-icp|file:PATH" in capsys.readouterr().err


def test_old_spellings_still_work_with_a_warning(capsys):
    assert main(["poses", "--source", "gt", "--sequence", "x", "--out", "o.txt",
                 "--no-progress", "--print-config"]) == 0
    captured = capsys.readouterr()
    assert "this source has no options" in captured.out
    assert "--source is deprecated; use --poses" in captured.err
    assert "--no-progress is deprecated; use --quiet" in captured.err
    with pytest.raises(SystemExit):
        main(["poses", "--help"])
    shown = capsys.readouterr().out
    assert "--poses" in shown and "--source" not in shown and "--no-progress" not in shown


def test_commands_without_a_config_say_so(capsys):
    for command in ("info", "view"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert "has no config" in " ".join(capsys.readouterr().out.split())


def test_poses_maps_a_synth_spec(tmp_path, monkeypatch, capsys):
    """`afmap poses` opens synth:SEED:FRAMES:WxH like `afmap run` (generated into ./cache)."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "gt.txt"
    assert main(["poses", "--sequence", "synth:7:12:160x48", "--poses", "gt", "--out", str(out),
                 "--quiet"]) == 0
    assert len(out.read_text().splitlines()) == 12
    metrics = json.loads((tmp_path / "gt.metrics.json").read_text())
    assert metrics["ate"]["rmse"] < 1e-9 and metrics["frames"] == 12   # gt against itself
    assert "wrote" in capsys.readouterr().out


def test_poses_config_errors_name_the_file_and_key(tmp_path, capsys):
    bad = tmp_path / "mono.yaml"
    bad.write_text("scale_polcy: none\n")
    assert main(["poses", "--poses", "orb-mono", "--sequence", "x", "--out", "o.txt",
                 "--config", str(bad), "--print-config"]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "scale_polcy" in err


def test_poses_set_takes_the_source_prefix_as_afmap_run_does(capsys):
    """--set KEY, poses.KEY and poses.SOURCE.KEY set the same option of afmap poses' source;
    another source's prefix is an error naming it."""
    for key in ("ground", "poses.ground", "poses.kiss-icp.ground"):
        assert main(["poses", "--poses", "kiss-icp", "--sequence", "x", "--out", "o.txt",
                     "--set", f"{key}=drop", "--print-config"]) == 0
        assert yaml.safe_load(capsys.readouterr().out)["ground"] == "drop"
    assert main(["poses", "--poses", "kiss-icp", "--sequence", "x", "--out", "o.txt",
                 "--set", "poses.orb-mono.camera=2", "--print-config"]) == 1
    assert "'orb-mono' is not the pose source of this command" in capsys.readouterr().err


# ------------------------------------------------------------------ configs.loading.load
def test_load_applies_dotted_overrides_over_the_file(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("tsdf:\n  voxel_size: 0.1\nposes: orb-stereo\n")
    cfg = load(RunConfig, path, {"tsdf.voxel_size": 0.05, "depth.camera": 3})
    assert (cfg.tsdf.voxel_size, cfg.depth.camera, cfg.poses) == (0.05, 3, "orb-stereo")
    assert load(RunConfig) == RunConfig()
    assert load(SynthConfig, overrides={"world.trees": 0.0}).world.trees == 0.0


@pytest.mark.parametrize("model", [RunConfig, TrainConfig, ModelConfig, SynthConfig,
                                   NoiseBenchConfig, MonoOrbConfig])
def test_load_names_the_file_and_the_key_in_errors(model, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("no_such_key: 1\n")
    with pytest.raises(ConfigError, match=rf"{path}: invalid .*no_such_key"):
        load(model, path)


def test_load_names_the_setting_that_cannot_be_applied(tmp_path):
    with pytest.raises(ConfigError, match=r"setting 'first_frame.x': first_frame is a value"):
        load(RunConfig, None, {"first_frame": 1, "first_frame.x": 2})
    with pytest.raises(ConfigError, match=r"run config: invalid run config: tsdf.voxel_size"):
        load(RunConfig, None, {"tsdf.voxel_size": "big"})
    with pytest.raises(ConfigError, match=r"absent.yaml: run config file not found"):
        load(RunConfig, tmp_path / "absent.yaml")
