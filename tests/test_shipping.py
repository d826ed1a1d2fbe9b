"""The checkpoint life cycle (pipeline.training.shipping, pipeline.training.candidate_scoring,
pipeline.experiments.checkpoint_scoring; scripts/ship_checkpoint.py, evaluate_candidate.py,
compare_checkpoints.py): a tiny model trained for two steps is shipped with its provenance,
an unfinished run is refused, a candidate is scored on a tiny held-out world, and a
checkpoint compared with a copy of itself differs by nothing."""
from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path

import pytest
import yaml

from afnet.checkpoint import load_checkpoint
from afnet.pose_noise import BENCHMARK_SETTINGS
from configs.loading import load
from configs.model import BRANCHES, tiny_model_options
from configs.train import TrainConfig
from pipeline.experiments.checkpoint_scoring import (
    compare_checkpoints, evaluate_candidate, ship_checkpoint)
from pipeline.experiments.noise_bench import NoiseBenchResult
from pipeline.training.candidate_scoring import bounds
from pipeline.training.shipping import UnshippableRun, copy_checkpoint, finished_summary

REPO = Path(__file__).resolve().parents[1]

#: The tests' tiny AFNet (configs.model.tiny_model_options) at 192x64.
TINY_MODEL = {**tiny_model_options(), "width": 192}
#: The tiny held-out worlds: one world of five frames (the scripts: 4000/4001, 40 frames).
SEEDS, FRAMES = (4000,), 5


def _config(folder: Path, cache: Path, steps: int = 2) -> Path:
    """A training config of TINY_MODEL on one 5-frame world, written as the scripts read it."""
    path = folder / "train.yaml"
    path.write_text(yaml.safe_dump({
        "model": TINY_MODEL,
        "data": {"synthetic": {"train_seeds": [11], "val_seeds": [12], "frames": 5,
                               "cache_dir": str(cache)}},
        "optim": {"batch_size": 2, "steps": steps, "max_lr": 1e-3},
        "val_every": 2, "checkpoint_every": 2, "out_dir": str(folder / "run"), "threads": 1}))
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("shipping_cache")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, cache) -> Path:
    """The config of a finished two-step training run (its folder: <config's folder>/run)."""
    from pipeline.training.trainer import Trainer

    config = _config(tmp_path_factory.mktemp("trained"), cache)
    assert Trainer(load(TrainConfig, config), progress=False).run()["finished"]
    return config


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_ship_writes_the_checkpoint_and_its_provenance(trained, cache, tmp_path):
    run = trained.parent / "run"
    out = tmp_path / "shipped" / "afnet_tiny.pt"
    shipped = ship_checkpoint(trained, out, heldout_seeds=list(SEEDS), heldout_frames=FRAMES,
                              init_configs=["configs/first.yaml"], first_command="stage one",
                              cache_dir=cache, progress=False)
    # The run's model.pt, byte for byte, and the two provenance files beside it; no temporary
    # file of the atomic writes is left.
    assert out.read_bytes() == (run / "model.pt").read_bytes()
    assert _files(out.parent) == ["afnet_tiny.provenance.json", "afnet_tiny.provenance.md",
                                  "afnet_tiny.pt"]
    assert (shipped.provenance_json, shipped.provenance_md) == (
        out.parent / "afnet_tiny.provenance.json", out.parent / "afnet_tiny.provenance.md")
    prov = json.loads(shipped.provenance_json.read_text())
    assert prov["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()
    assert prov["bytes"] == out.stat().st_size and prov["checkpoint"] == str(out)
    assert prov["command"] == ("stage one && .venv/bin/afmap train --config configs/first.yaml"
                               f" && .venv/bin/afmap train --config {trained}")
    summary = json.loads((run / "summary.json").read_text())
    model, _ = load_checkpoint(out)
    assert prov["parameters"] == sum(p.numel() for p in model.parameters())
    assert prov["model_config"] == model.config.model_dump(mode="json")
    assert (prov["train_seeds"], prov["validation_seeds"], prov["heldout_seeds"]) == ([11], [12], [4000])
    assert (prov["steps"], prov["batch_size"], prov["resumed_from_step"]) == (2, 2, 0)
    assert prov["wall_time_s"] == summary["wall_time_s"] > 0
    assert prov["total_wall_time_s"] == summary["total_training_s"]
    assert prov["stage_steps"] == {"joint": 2} and prov["real_heldout"] == {}
    assert prov["validation"] == summary["validation"]
    assert set(prov["machine"]) == {"cpu", "cores", "torch", "torch_threads", "python", "platform"}
    bench = prov["heldout_noise_bench"]
    assert bench["settings"] == list(BENCHMARK_SETTINGS) and len(bench["sequences"]) == 1
    assert set(bench["r_rel"]) == set(BRANCHES)
    # The markdown: the record's figures, the validation and bench tables, metrics.csv verbatim.
    md = shipped.provenance_md.read_text()
    assert md == shipped.markdown and md.startswith("# Provenance of `afnet_tiny.pt`\n")
    assert f"- sha256 `{prov['sha256']}`" in md and "held out: [4000]" in md
    fuse = bench["overall"]["0"]["fuse"]["abs_rel"]
    assert f"| fuse | {fuse:.4f} | " in md
    assert f"| fuse | {summary['validation']['fuse']['abs_rel']:.4f} |" in md
    assert md.endswith("\n".join(["```", *(run / "metrics.csv").read_text().splitlines(), "```"]) + "\n")


def test_ship_refuses_a_run_that_cannot_be_shipped(trained, cache, tmp_path):
    from pipeline.training.trainer import Trainer

    # A run stopped after its first step: not finished.
    config = _config(tmp_path, cache)
    Trainer(load(TrainConfig, config), progress=False, stop_after=1).run()
    out = tmp_path / "out" / "afnet.pt"
    with pytest.raises(UnshippableRun, match="has not finished; resume it first"):
        ship_checkpoint(config, out, heldout_seeds=SEEDS, heldout_frames=FRAMES, cache_dir=cache)
    assert not out.parent.exists()
    # A finished run whose wall time is unknown (it resumed from a checkpoint written before
    # the trainer recorded it): the script's message, through the script, and nothing written.
    old = tmp_path / "old_run"
    old.mkdir()
    summary = json.loads((trained.parent / "run" / "summary.json").read_text())
    (old / "summary.json").write_text(json.dumps({**summary, "wall_time_s": None}))
    spec = importlib.util.spec_from_file_location("ship_checkpoint_script",
                                                  REPO / "scripts" / "ship_checkpoint.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    with pytest.raises(SystemExit) as exit_:
        script.main(["--config", str(trained), "--run", str(old), "--out", str(out)])
    assert str(exit_.value) == (
        f"{old}/summary.json: the run's training time is unknown (it, or a run it was built on, "
        "resumed from a checkpoint written before the trainer recorded its wall time); the "
        "provenance cannot state it")
    assert not out.parent.exists()
    assert finished_summary(trained.parent / "run")["steps"] == 2


def test_a_failed_copy_leaves_the_shipped_file_as_it_was(trained, tmp_path):
    out = tmp_path / "afnet.pt"
    out.write_bytes(b"the checkpoint shipped before")
    with pytest.raises(FileNotFoundError):
        copy_checkpoint(tmp_path / "no_run", out)
    assert out.read_bytes() == b"the checkpoint shipped before" and _files(tmp_path) == ["afnet.pt"]
    assert copy_checkpoint(trained.parent / "run", out) == out
    assert out.read_bytes() == (trained.parent / "run" / "model.pt").read_bytes()


def test_evaluate_candidate_gives_the_figures_the_script_prints(trained, cache, tmp_path):
    checkpoint = trained.parent / "run" / "model.pt"
    printed = []
    figures = evaluate_candidate(checkpoint, json_path=tmp_path / "bounds.json", seeds=SEEDS,
                                 frames=FRAMES, real_drive=tmp_path / "no_drive", cache_dir=cache,
                                 echo=printed.append)
    assert list(figures) == ["checkpoint", "total_training_s", "noise_bench", "r_rel", "bounds",
                             "pure_matcher_delta_0.05"]
    assert json.loads((tmp_path / "bounds.json").read_text()) == figures
    summary = json.loads((trained.parent / "run" / "summary.json").read_text())
    assert figures["checkpoint"] == str(checkpoint)
    assert figures["total_training_s"] == summary["total_training_s"]
    assert list(figures["noise_bench"]) == list(BENCHMARK_SETTINGS)
    assert all(set(v) == set(BRANCHES) and all(0 < a < 10 for a in v.values())
               for v in figures["noise_bench"].values())
    assert [b["bound"] for b in figures["bounds"]][:2] == ["6: fused <= 0.08", "6: fused <= better branch"]
    assert len(figures["bounds"]) == 10 and all(isinstance(b["met"], bool) for b in figures["bounds"])
    pm = figures["pure_matcher_delta_0.05"]
    for b in BRANCHES:
        # At true poses the pure matcher scores the bench's setting 0 (same frames, same depth).
        assert pm[b]["true"] == pytest.approx(figures["noise_bench"]["0"][b], rel=1e-6)
        assert pm[b]["ratio"] == pytest.approx(pm[b]["scaled"] / pm[b]["true"])
    # What the script prints: the header, a row per setting, R-Rel, the bounds, the pure
    # matcher, and the absent real drive.
    text = "\n".join(printed)
    assert printed[0].startswith(f"{checkpoint}: held out (4000,), ")
    v = figures["noise_bench"]["0.05"]
    assert f"| 0.05 | {v['fuse']:.4f} | {v['single']:.4f} | {v['multi']:.4f} |" in text
    assert f"| R-Rel | {figures['r_rel']['fuse']:.4f} |" in text
    assert "| 6: fused <= 0.08 | " in text and "A pure matcher with these errors at delta 0.05" in text
    assert printed[-1] == f"\n(no real frames: {tmp_path / 'no_drive'} is absent)"


def test_bounds_of_a_candidate_that_meets_them_all():
    overall = {s: {"fuse": {"abs_rel": 0.06 * k}, "single": {"abs_rel": 0.08 * k},
                   "multi": {"abs_rel": 0.065 * k}}
               for s, k in zip(BENCHMARK_SETTINGS, (1.0, 1.1, 1.3, 1.4, 1.6))}
    res = NoiseBenchResult(tuple(BENCHMARK_SETTINGS), ["a"], overall=overall)
    met = {b.name: b.met for b in bounds(res)}
    assert all(met.values()), met
    overall["0"]["fuse"]["abs_rel"] = 0.075  # above 0.07 and the multi-view branch
    met = {b.name: b.met for b in bounds(res)}
    assert [n for n, ok in met.items() if not ok] == [
        "6: fused <= better branch", "17: fused <= both at every setting", "17: fused <= 0.07"]


def test_a_checkpoint_compared_with_itself_differs_by_nothing(trained, cache, tmp_path):
    model = (trained.parent / "run" / "model.pt").read_bytes()
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    a.write_bytes(model)
    b.write_bytes(model)
    cmp = compare_checkpoints([str(a), str(b)], seeds=(4000, 4001), frames=FRAMES,
                              out=tmp_path / "compare", cache_dir=cache)
    ra, rb = cmp.results[str(a)], cmp.results[str(b)]
    assert ra == rb and list(ra["per_world"]) == [4000, 4001]
    assert ra["sha256"] == hashlib.sha256(model).hexdigest() and ra["fusion"] == "af"
    assert 0 <= ra["fused_no_worse_worlds"] <= 2
    lines = cmp.markdown.splitlines()
    assert lines[0] == ("# Checkpoints on selection worlds [4000, 4001] (5 frames each, "
                        "ground-truth poses, 1..60 m)")
    rows = [line.split(" | ", 1)[1] for line in lines if line.startswith(f"| {tmp_path}")]
    assert len(rows) == 2 and rows[0] == rows[1]  # the same figures after the name
    for seed in (4000, 4001):
        cells = next(line for line in lines if line.startswith(f"| {seed} |")).split(" | ")[1:]
        assert cells[0] == cells[1].rstrip(" |")
    assert cmp.md_path.read_text() == cmp.markdown
    record = json.loads(cmp.json_path.read_text())
    assert record["seeds"] == [4000, 4001] and record["frames"] == FRAMES
    assert list(record["checkpoints"]) == [str(a), str(b)]
    assert record["checkpoints"][str(a)]["per_world"]["4000"] == ra["per_world"][4000]
