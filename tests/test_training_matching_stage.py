"""The matching stage (stage: matching): `afmap train` trains the cost volume alone on a tiny
synthetic fixture, its loss falls, only the matching part moves, and its model loads;
configs/train_matching.yaml is what scripts/matching_stage.py trained, and the script's old
flags still reach the same keys."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch
import yaml

from afmap_core.errors import ConfigError
from configs.loading import load
from configs.model import tiny_model_options
from configs.train import TrainConfig

REPO = Path(__file__).resolve().parents[1]
STEPS = 8


def _cfg(tmp_path: Path, cache: Path, **over) -> TrainConfig:
    data = {
        "stage": "matching",
        "model": dict(tiny_model_options(), width=192),
        "data": {"synthetic": {"train_seeds": [11], "val_seeds": [], "frames": 5,
                               "cache_dir": str(cache)}},
        "optim": {"batch_size": 2, "steps": STEPS, "max_lr": 3e-3},
        "matching": {"eval_seeds": [12], "eval_frames": 4, "eval_every": 2},
        "val_every": STEPS, "checkpoint_every": 4, "out_dir": str(tmp_path / "run"), "threads": 1,
        "channels_last": False,
    }
    data.update(over)
    return TrainConfig.model_validate(data)


def test_matching_stage_trains_the_cost_volume_alone(tmp_path, synth_cache):
    from afnet.checkpoint import load_checkpoint
    from afnet.model import AFNet
    from pipeline.evaluation.depth_bands import SETTINGS
    from pipeline.training.matching_stage import READOUTS, MatchingStep, matching_parameters
    from pipeline.training.trainer import Trainer

    cfg = _cfg(tmp_path, synth_cache)
    trainer = Trainer(cfg, progress=False)
    data = trainer.prepare_data()
    summary = trainer.run()
    assert summary["finished"] and summary["stage_steps"] == {"matching": STEPS}
    run = tmp_path / "run"

    # The output checkpoint loads as a whole AFNet of the config's model.
    model, extra = load_checkpoint(run / "model.pt")
    assert model.config == cfg.model_config_resolved() and extra["train_summary"]["steps"] == STEPS

    # Only what builds the cost volume moved; the decoders are the fresh model's.
    torch.manual_seed(cfg.seed)
    fresh = AFNet(cfg.model_config_resolved(), cfg.sources)
    start, end = fresh.state_dict(), model.state_dict()
    trained = {id(p) for p in matching_parameters(model)}
    names = {n for n, p in model.named_parameters() if id(p) in trained}
    moved = {k for k in end if not torch.equal(start[k], end[k])}
    assert moved & names
    assert all(k.startswith(("backbone.", "matching.", "cost_volume.")) for k in moved), sorted(moved)[:5]

    # Its loss falls: the same batch scores lower after the stage than before it.
    step = MatchingStep(cfg, cfg.model_config_resolved(), torch.device("cpu"))
    torch.manual_seed(123)
    batch = step.batch(data.train, 0, trainer.dist)
    with torch.no_grad():
        before, after = (float(step.loss(m, m, batch).total) for m in (fresh.train(), model.train()))
    assert after < before, (before, after)

    # The validation: the volume's depth per setting and read-out, in eval.json and the history.
    result = json.loads((run / "eval.json").read_text())
    assert list(result) == list(SETTINGS) and all(list(by) == list(READOUTS) for by in result.values())
    assert result["0"]["volume soft-argmax"]["1-80"]["frames"] == 2
    assert set(summary["validation"]) == {f"{r.removeprefix('volume ')} {s}" for s in SETTINGS for r in READOUTS}
    rows = (run / "metrics.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith(f"{STEPS},")
    assert "loss_ce" in rows[0] and (run / "curves.png").stat().st_size > 1000


def test_matching_stage_configs_are_checked_before_work(tmp_path):
    base = {"stage": "matching", "model": "cpu"}
    for extra, match in (({"optim": {"steps": 10, "fusion_steps": 5}}, "fusion_steps must be 0"),
                         ({"augment": {"flip_prob": 0.5}}, r"does not read \['augment'\]"),
                         ({"volume_loss_weight": 1.0}, "volume_loss_weight")):
        p = tmp_path / "c.yaml"
        p.write_text(yaml.safe_dump({**base, **extra}))
        with pytest.raises(ConfigError, match=match):
            load(TrainConfig, p)
    p.write_text(yaml.safe_dump({"matching": {"ce_weight": 0.2}}))
    with pytest.raises(ConfigError, match="configures stage 'matching'"):
        load(TrainConfig, p)
    # The effective config a run writes (every key, defaults included) reads back.
    cfg = load(TrainConfig, REPO / "configs" / "train_matching.yaml")
    again = TrainConfig.model_validate(yaml.safe_load(yaml.safe_dump(cfg.model_dump(mode="json"))))
    assert again == cfg


def test_the_config_is_what_the_script_trained():
    """configs/train_matching.yaml holds scripts/matching_stage.py's defaults (before it
    became a wrapper): afnet_cpu at 1..80 m, sources 0.7 m apart, the 24 worlds 1000-1023 of
    100 frames, 1200 steps of batch 4 at lr 1e-3, CE weight 0.1, checkpoints every 50 steps,
    scored on 4000/4001 (40 frames, every 2nd)."""
    from configs.model import load_preset

    cfg = load(TrainConfig, REPO / "configs" / "train_matching.yaml")
    assert cfg.stage == "matching"
    assert cfg.model_config_resolved() == load_preset("cpu").model_copy(update={"max_depth": 80.0})
    assert cfg.sources.min_baseline == 0.7 and cfg.seed == 0 and cfg.threads == 2
    s = cfg.data.synthetic
    assert s.train_seeds == list(range(1000, 1024)) and s.frames == 100 and s.val_seeds == []
    o = cfg.optim
    assert (o.steps, o.batch_size, o.max_lr, o.weight_decay, o.pct_start, o.grad_clip) == (
        1200, 4, 1e-3, 1e-2, 0.1, 5.0)
    assert (o.schedule, o.anneal_strategy, o.cycle_momentum, o.fusion_steps) == ("steps", "cos", True, 0)
    m = cfg.matching
    assert (m.ce_weight, m.exposure, m.crop, m.data_size, m.eval_size) == (0.1, 0.2, None, None, None)
    assert (m.eval_seeds, m.eval_frames, m.eval_every) == ([4000, 4001], 40, 2)
    assert cfg.checkpoint_every == 50 and cfg.val_every == 1200 and not cfg.channels_last
    assert cfg.data_size() == (320, 96)


def test_the_scripts_old_flags_set_the_configs_keys():
    path = REPO / "scripts" / "matching_stage.py"
    spec = importlib.util.spec_from_file_location("matching_stage_script", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    argv = ["--steps", "30", "--depth-planes", "inverse", "--matching-scale", "2", "--seeds", "1000-1011",
            "--data-size", "640x192", "--crop", "320x96", "--eval-size", "640x192", "--lr", "2e-3"]
    cfg = script.config(script.arguments().parse_args(argv))
    model = cfg.model_config_resolved()
    assert (model.depth_planes, model.matching_scale, model.max_depth) == ("inverse", 2, 80.0)
    assert cfg.optim.steps == 30 and cfg.val_every == 30 and cfg.optim.max_lr == 2e-3
    assert cfg.data.synthetic.train_seeds == list(range(1000, 1012))
    assert cfg.data_size() == (640, 192) and cfg.matching.crop == (320, 96)
    assert cfg.matching.eval_size == (640, 192)
