"""The shipped checkpoint on synthetic sequences from seeds never used in training.

Held-out seeds 4000 and 4001 (training used 1000-1023, validation 9000-9001), at
the network's own resolution, ground-truth poses, the AFNet protocol (1..60 m).
Bounds of the first training issue (6): fused AbsRel <= 0.08 and no worse than
the better branch; under delta = 0.05 and ID the fused AbsRel within 5 % of the
single-view AbsRel; R-Rel of fused below R-Rel of multi-view. Bounds of issue 17
(a multi-view branch that matches): fused <= 0.07; multi-view <= 0.85 x
single-view; multi-view at delta 0.05 >= 1.3 x and at ID >= 1.5 x its true-pose
figure; fused <= both branches at every setting; R-Rel fused <= 0.95 x R-Rel
multi-view. The real-image bounds are in tests/test_real_depth.py.
"""
from __future__ import annotations

import pytest

from configs.run import SHIPPED_CHECKPOINT
from configs.synth import SynthConfig

#: Minutes-scale module: left out of the fast tier (`make test-fast`).
pytestmark = pytest.mark.slow

HELD_OUT_SEEDS = (4000, 4001)


@pytest.fixture(scope="module")
def bench(synth_cache):
    if not SHIPPED_CHECKPOINT.is_file():
        pytest.fail(f"the shipped checkpoint {SHIPPED_CHECKPOINT} is missing")
    from afnet.checkpoint import load_checkpoint
    from pipeline.data.synth import generate_sequence
    from pipeline.experiments.noise_bench import run_noise_bench

    model, extra = load_checkpoint(SHIPPED_CHECKPOINT)
    seqs = []
    for seed in HELD_OUT_SEEDS:
        cfg = SynthConfig(seed=seed, frames=40, width=model.config.width,
                          height=model.config.height, cameras=(2,), lidar=False)
        root = synth_cache / f"heldout{seed}_f40"
        seqs.append(generate_sequence(cfg, root, "00", progress=False))
    return run_noise_bench(model, seqs, 2, progress=False), extra


def test_checkpoint_records_its_training(bench):
    _, extra = bench
    summary = extra["train_summary"]
    init = summary.get("init_from") or {}  # the run this one started from
    assert summary["finished"] and summary["steps"] + (init.get("steps") or 0) >= 1000
    # The training budget: 120 minutes on this machine for every run behind the checkpoint.
    assert summary["total_training_s"] <= 120 * 60
    assert summary["total_training_s"] >= summary["wall_time_s"] + (init.get("wall_time_s") or 0) - 1


def _abs_rel(res, setting="0"):
    return {b: res.overall[setting][b]["abs_rel"] for b in ("fuse", "single", "multi")}


def test_fused_abs_rel_at_most_0_08_on_held_out_seeds(bench):
    m = _abs_rel(bench[0])
    assert m["fuse"] <= 0.08, m
    assert m["fuse"] < 1.05 * min(m["single"], m["multi"]), m  # near the better branch at least


def test_fused_no_worse_than_the_better_branch(bench):
    m = _abs_rel(bench[0])
    assert m["fuse"] <= min(m["single"], m["multi"]), m


def test_robust_to_pose_noise_in_the_papers_sense(bench):
    res, _ = bench
    for s in ("0.05", "ID"):
        fuse = res.overall[s]["fuse"]["abs_rel"]
        single = res.overall[s]["single"]["abs_rel"]
        assert fuse <= 1.05 * single, (s, fuse, single)
    assert res.r_rel("fuse") < res.r_rel("multi")


def test_fused_no_worse_than_either_branch_at_every_setting(bench):
    res, _ = bench
    for s in res.settings:
        m = _abs_rel(res, s)
        assert m["fuse"] <= min(m["single"], m["multi"]), (s, m)


# Issue 17's bounds for a multi-view branch that matches across views. The shipped
# checkpoint (checkpoints/README.md) does not meet them yet: its multi-view branch
# matches (ID costs it 16 %) but its depth is still mostly from image cues.
MULTI_VIEW_NOT_YET = ("held out the multi-view branch of the shipped checkpoint leads single-view but not "
                      "by 15 % (0.0790 against 0.0883) and moves +1.8 % at delta 0.05 (+16 % at ID); "
                      "a pure matcher with its errors would move +24 % at delta 0.05 "
                      "(scripts/evaluate_candidate.py, benchmarks/RESULTS_probe.md)")


@pytest.mark.xfail(strict=False, reason="held-out fused 0.0785 (issue 17 asks <= 0.07); " + MULTI_VIEW_NOT_YET)
def test_fused_abs_rel_at_most_0_07_on_held_out_seeds(bench):
    m = _abs_rel(bench[0])
    assert m["fuse"] <= 0.07, m


@pytest.mark.xfail(strict=False, reason=MULTI_VIEW_NOT_YET)
def test_multi_view_beats_single_view(bench):
    m = _abs_rel(bench[0])
    assert m["multi"] <= 0.85 * m["single"], m


@pytest.mark.xfail(strict=False, reason=MULTI_VIEW_NOT_YET)
def test_multi_view_depth_reacts_to_the_poses(bench):
    # A branch that matches across views gets much worse when the relative poses are
    # 5 % off or gone (the paper's AFNet(d_m): +84 % at delta 0.05); one that ignores
    # the poses does not change at all.
    res, _ = bench
    exact = res.overall["0"]["multi"]["abs_rel"]
    assert res.overall["0.05"]["multi"]["abs_rel"] >= 1.3 * exact
    assert res.overall["ID"]["multi"]["abs_rel"] >= 1.5 * exact


@pytest.mark.xfail(strict=False, reason="R-Rel fused 0.0845 against 0.95 x 0.0868 = 0.0825 for multi-view; "
                   + MULTI_VIEW_NOT_YET)
def test_fused_r_rel_well_below_multi_view(bench):
    res, _ = bench
    assert res.r_rel("fuse") <= 0.95 * res.r_rel("multi")
