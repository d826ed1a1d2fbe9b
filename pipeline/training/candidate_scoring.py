"""Scoring a candidate checkpoint: the worlds it is scored on and what its scores say.

- `heldout_sequences`: synthetic worlds never used in training (the tests' held-out seeds
  4000/4001, the selection seeds 5000-5005), generated at the model's size;
- `bounds(res)`: tests/test_shipped_checkpoint.py's bounds (issues 6 and 17) on a
  pose-noise benchmark result, each with its figures and whether it is met;
- `pure_matcher_reaction`: what a pure matcher with the branches' errors would show at
  delta 0.05;
- `comparison_entry` / `comparison_markdown` / `comparison_record`: the side-by-side of
  checkpoints on the selection worlds (scripts/compare_checkpoints.py).

Running the benchmark itself is `pipeline.experiments` (a layer above this one):
`pipeline.experiments.checkpoint_scoring` runs it and reads it with these.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, NamedTuple, Protocol, Sequence

from afmap_core.geometry import resize_image
from afmap_core.kitti import KittiSequence
from afnet.pose_noise import noise_signs
from afnet.sequence import SequenceDepthEstimator
from configs.model import BRANCHES, ModelConfig
from configs.synth import SynthConfig
from pipeline.data.synth import generate_sequence
from pipeline.evaluation.depth_metrics import PROTOCOLS, depth_metrics, mean_metrics
from pipeline.evaluation.ground_truth import ground_truth_depth, ground_truth_kind

#: The checkout's cache of the held-out worlds (cache/synth/<prefix><seed>_f<frames>).
HELDOUT_CACHE = Path(__file__).resolve().parents[2] / "cache" / "synth"
#: The held-out worlds of tests/test_shipped_checkpoint.py (40 frames each).
HELD_OUT_SEEDS = (4000, 4001)
#: The selection worlds of scripts/compare_checkpoints.py: used neither in training
#: (1000-1023), validation (9000/9001) nor the held-out evaluation (4000/4001).
SELECTION_SEEDS = tuple(range(5000, 5006))
#: The pose-noise delta of the pure-matcher reaction (the bench's 0.05 setting).
DELTA = 0.05


class BenchResult(Protocol):
    """What these functions read of a pose-noise benchmark result
    (pipeline.experiments.noise_bench.NoiseBenchResult)."""

    settings: tuple[str, ...]
    #: overall[setting][branch] -> mean metrics ({"abs_rel": ..., ...}) over all frames
    overall: dict
    #: per_sequence[name][setting][branch] -> mean metrics over that sequence's frames
    per_sequence: dict

    def r_rel(self, branch: str) -> float: ...

    def as_dict(self) -> dict: ...


class Bound(NamedTuple):
    """One bound of the shipped checkpoint's tests: its name ("17: fused <= 0.07"), the
    figures it was decided on (text), and whether it is met."""

    name: str
    figures: str
    met: bool


def heldout_sequences(model_cfg: ModelConfig, seeds: Sequence[int] = HELD_OUT_SEEDS,
                      frames: int = 40, cache_prefix: str = "heldout",
                      cache_dir: str | Path = HELDOUT_CACHE) -> list[KittiSequence]:
    """Synthetic worlds `seeds` (`frames` frames each) at the model's size
    (model_cfg.width x model_cfg.height pixels), camera 2 only, no LiDAR (dense ground-truth
    depth), cached under <cache_dir>/<cache_prefix><seed>_f<frames>."""
    return [generate_sequence(SynthConfig(seed=s, frames=frames, width=model_cfg.width,
                                          height=model_cfg.height, cameras=(2,), lidar=False),
                              Path(cache_dir) / f"{cache_prefix}{s}_f{frames}", "00",
                              progress=False)
            for s in seeds]


def pure_matcher_reaction(model, seqs: Sequence[KittiSequence], cam: int = 2,
                          delta: float = DELTA) -> dict[str, dict[str, float]]:
    """AbsRel of each branch at true poses and of c * depth (c = 1 +- delta, the bench's
    halves): {branch: {"true": a, "scaled": b, "ratio": b / a}} over all frames of `seqs`
    (AFNet protocol, 1..60 m, at the model's size; model: AFNet in eval mode).

    Scaling a window's relative poses by c moves depth triangulated from them by c, so a
    branch whose depth came from matching alone, with the true-pose errors it has, would
    score b at delta; b / a is the most the delta-0.05 bound (>= 1.3 x) can see of it."""
    proto = PROTOCOLS["afnet"]
    size = (model.config.width, model.config.height)
    rows = {b: {"true": [], "scaled": []} for b in BRANCHES}
    for seq in seqs:
        K_img = seq.calib.K(cam)
        stage = SequenceDepthEstimator.for_camera(model, seq, cam, seq.gt_poses)
        kind = ground_truth_kind(seq, cam)
        signs = noise_signs(len(seq), 0)  # the bench's halves (seed 0, every frame)
        for t in range(len(seq)):
            _, K = resize_image(seq.image(t, cam), K_img, size)
            gt = ground_truth_depth(seq, kind, t, cam, K, size)
            d = stage.estimate(t, "0", 1)
            c = 1.0 + int(signs[t]) * delta
            for b in BRANCHES:
                pred = d.depth(b)
                rows[b]["true"].append(depth_metrics(pred, gt, proto))
                rows[b]["scaled"].append(depth_metrics(c * pred, gt, proto))
    out = {}
    for b in BRANCHES:
        a = mean_metrics(rows[b]["true"])["abs_rel"]
        s = mean_metrics(rows[b]["scaled"])["abs_rel"]
        out[b] = {"true": a, "scaled": s, "ratio": s / a}
    return out


def noise_bench_figures(res: BenchResult) -> dict[str, dict]:
    """{"noise_bench": {setting: {branch: AbsRel}}, "r_rel": {branch: R-Rel}} of `res`."""
    return {"noise_bench": {s: {b: res.overall[s][b]["abs_rel"] for b in ("fuse", "single", "multi")}
                            for s in res.settings},
            "r_rel": {b: res.r_rel(b) for b in ("fuse", "single", "multi")}}


def bounds(res: BenchResult) -> list[Bound]:
    """tests/test_shipped_checkpoint.py's bounds on `res` (a benchmark with the settings
    "0", "0.05" and "ID" among its own), in the tests' order."""
    ab = {s: {b: res.overall[s][b]["abs_rel"] for b in ("fuse", "single", "multi")} for s in res.settings}
    m = ab["0"]
    rr = {b: res.r_rel(b) for b in ("fuse", "single", "multi")}
    every = all(ab[s]["fuse"] <= min(ab[s]["single"], ab[s]["multi"]) for s in res.settings)
    worst = max(res.settings, key=lambda s: ab[s]["fuse"] - min(ab[s]["single"], ab[s]["multi"]))
    return [Bound(*b) for b in [
        ("6: fused <= 0.08", f"{m['fuse']:.4f}", m["fuse"] <= 0.08),
        ("6: fused <= better branch", f"{m['fuse']:.4f} / {m['single']:.4f} / {m['multi']:.4f}",
         m["fuse"] <= min(m["single"], m["multi"])),
        ("6: delta 0.05 and ID fused <= 1.05 x single",
         f"{ab['0.05']['fuse']:.4f} vs {ab['0.05']['single']:.4f}; {ab['ID']['fuse']:.4f} vs {ab['ID']['single']:.4f}",
         all(ab[s]["fuse"] <= 1.05 * ab[s]["single"] for s in ("0.05", "ID"))),
        ("6: R-Rel fused < multi", f"{rr['fuse']:.4f} vs {rr['multi']:.4f}", rr["fuse"] < rr["multi"]),
        ("17: fused <= both at every setting", f"worst {worst}: {ab[worst]['fuse']:.4f} / "
         f"{ab[worst]['single']:.4f} / {ab[worst]['multi']:.4f}", every),
        ("17: fused <= 0.07", f"{m['fuse']:.4f}", m["fuse"] <= 0.07),
        ("17: multi <= 0.85 x single", f"{m['multi'] / m['single']:.3f} x", m["multi"] <= 0.85 * m["single"]),
        ("17: multi at delta 0.05 >= 1.3 x", f"{ab['0.05']['multi'] / m['multi']:.3f} x",
         ab["0.05"]["multi"] >= 1.3 * m["multi"]),
        ("17: multi at ID >= 1.5 x", f"{ab['ID']['multi'] / m['multi']:.3f} x", ab["ID"]["multi"] >= 1.5 * m["multi"]),
        ("17: R-Rel fused <= 0.95 x multi", f"{rr['fuse']:.4f} vs {0.95 * rr['multi']:.4f}",
         rr["fuse"] <= 0.95 * rr["multi"]),
    ]]


def real_frames_bound(real: Mapping[str, Any]) -> bool:
    """Issue 17's bound on the held-back real frames (score_real's figures): fused AbsRel
    <= 0.15 and delta < 1.25 >= 0.80 (KITTI protocol)."""
    return real["fuse"]["raw"]["abs_rel"] <= 0.15 and real["fuse"]["raw"]["a1"] >= 0.80


def comparison_entry(sha256: str, fusion: str, bench: BenchResult,
                     seeds: Sequence[int]) -> dict:
    """One checkpoint's row of the comparison, from its benchmark `bench` at setting "0" on
    the worlds `seeds` (in the bench's sequence order): {"sha256", "fusion", "overall":
    {branch: AbsRel over all frames}, "per_world": {seed: {branch: AbsRel}},
    "fused_no_worse_worlds": worlds where fused <= the better branch}."""
    per_world = {seed: {b: v["0"][b]["abs_rel"] for b in BRANCHES}
                 for seed, v in zip(seeds, bench.per_sequence.values())}
    overall = {b: bench.overall["0"][b]["abs_rel"] for b in BRANCHES}
    return {"sha256": sha256, "fusion": fusion, "overall": overall, "per_world": per_world,
            "fused_no_worse_worlds": sum(m["fuse"] <= min(m["single"], m["multi"])
                                         for m in per_world.values())}


def comparison_markdown(results: Mapping[str, dict], seeds: Sequence[int], frames: int) -> str:
    """compare.md of `results` ({name: comparison_entry}) on the worlds `seeds` of `frames`
    frames: the overall AbsRel table, then the per-world one. Ends with a newline."""
    seeds = list(seeds)
    lines = [f"# Checkpoints on selection worlds {seeds} ({frames} frames each, "
             "ground-truth poses, 1..60 m)", "",
             "| checkpoint | fusion | fused | single | multi | worlds with fused <= better branch |",
             "|---|---|---|---|---|---|"]
    for path, r in results.items():
        o = r["overall"]
        lines.append(f"| {path} (`{r['sha256'][:8]}`) | {r['fusion']} | {o['fuse']:.4f} | "
                     f"{o['single']:.4f} | {o['multi']:.4f} | {r['fused_no_worse_worlds']}/{len(seeds)} |")
    lines += ["", "Per world, fused / single / multi AbsRel:", "",
              "| seed | " + " | ".join(p for p in results) + " |",
              "|---|" + "---|" * len(results)]
    for seed in seeds:
        cells = [f"{r['per_world'][seed]['fuse']:.4f} / {r['per_world'][seed]['single']:.4f} / "
                 f"{r['per_world'][seed]['multi']:.4f}" for r in results.values()]
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def comparison_record(results: Mapping[str, dict], seeds: Sequence[int], frames: int) -> dict:
    """compare.json of `results`: {"seeds", "frames", "checkpoints": {name: entry with its
    per_world keyed by str(seed)}}."""
    return {"seeds": list(seeds), "frames": frames,
            "checkpoints": {p: {**r, "per_world": {str(k): v for k, v in r["per_world"].items()}}
                            for p, r in results.items()}}
