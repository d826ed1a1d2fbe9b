"""The paper's SLAM-pose table with the shipped checkpoint on two held-out synthetic sequences.

Issue 17: the multi-view depth orders the pose sources by their trajectory error
whenever two sources' ATEs differ by 3x or more (ground truth, ATE 0, against every
other source included): a branch that matches across views is hurt more by worse
poses. Seeds 4300/4301, 100 frames (training used 1000-1023), the four pose sources
of `afmap table`; benchmarks/RESULTS_reports.md has the same table from the CLI.
The criterion holds for every pair whose worse ATE is above 3 cm; below that (orb-stereo
against ground truth) the depth's response is smaller than what differs between CPUs,
so that part is an xfail, not a pass by luck.
"""
from __future__ import annotations

import itertools

import pytest

from configs.run import SHIPPED_CHECKPOINT, RunConfig

#: Minutes-scale module: left out of the fast tier (`make test-fast`).
pytestmark = pytest.mark.slow

SEQUENCES = ("synth:4300:100", "synth:4301:100")
SOURCES = ("gt", "orb-stereo", "orb-mono", "kiss-icp")
TABLE_CAMERAS = (0, 1, 2)


@pytest.fixture(scope="module")
def table(synth_cache, tmp_path_factory):
    if not SHIPPED_CHECKPOINT.is_file():
        pytest.fail(f"the shipped checkpoint {SHIPPED_CHECKPOINT} is missing")
    from pipeline.data.sequence_spec import parse_synth_spec
    from pipeline.data.synth_cache import cached_sequence
    from pipeline.experiments.slam_table import run_slam_table

    # The cameras the table reads (ORB on 0 and 1, AFNet on 2) and the LiDAR: a world renders
    # each sensor's rays on their own, so these are the spec's files bit for bit (the same
    # runs as `afmap table --sequences synth:4300:100 ...`) without camera 3's fifth of the
    # rendering.
    seqs = [(s, cached_sequence(parse_synth_spec(s).model_copy(update={"cameras": TABLE_CAMERAS}),
                                synth_cache, progress=False, wait=True)) for s in SEQUENCES]
    base = RunConfig.model_validate({"record": {"enabled": False}})
    return run_slam_table(seqs, list(SOURCES), tmp_path_factory.mktemp("slam_table"), base, progress=False)


#: The ATE from which a source's pose error shows in the depth beyond the runs' own noise.
#: orb-stereo's 1.4-2.3 cm on these 43 m drives (0.05 % of the path) leave the multi-view
#: AbsRel within 5e-5 of ground truth's, above it on one CPU and below on another (4300:
#: gt 0.087603; orb-stereo 0.087617 at ATE 0.017 m on an AMD EPYC, 0.087559 at 0.020 m
#: on an Intel Xeon, whose arithmetic differs in the last bits, enough to move the ORB
#: sources' tracks); the smallest ATE above it, kiss-icp's 4.1 cm on 4300 with the road
#: registered as it is, costs 5e-4 on both. kiss-icp's default `ground: split` tracks these
#: streets to 1.5-1.7 cm, below the bound, with a multi-view AbsRel 2.2e-4 below orb-mono's
#: (6.4 cm) on 4301 on an Intel Xeon with AMX (benchmarks/RESULTS_reports.md): its rotation
#: is 4-5 times noisier from frame to frame than orb-stereo's, which ATE does not see.
RESOLVED_ATE_M = 0.03


def _pairs_out_of_order(table, label: str, branch: str, min_ate: float = 0.0) -> list:
    cells = {s: table.cells[(label, s)] for s in SOURCES}
    assert all(not c.error for c in cells.values()), {s: c.error for s, c in cells.items()}
    out = []
    for a, b in itertools.combinations(SOURCES, 2):
        better, worse = sorted((a, b), key=lambda s: cells[s].ate)
        if cells[worse].ate >= 3 * cells[better].ate and cells[worse].ate > min_ate:
            if not cells[better].abs_rel(branch) < cells[worse].abs_rel(branch):
                out.append((better, worse, cells[better].ate, cells[worse].ate,
                            cells[better].abs_rel(branch), cells[worse].abs_rel(branch)))
    return out


@pytest.mark.parametrize("label", SEQUENCES)
def test_multi_view_depth_follows_the_trajectory_error(table, label):
    # Every pair whose ATEs differ 3x, the worse above RESOLVED_ATE_M (ground truth against
    # kiss-icp and orb-mono on both sequences, orb-stereo against the worse of them).
    assert _pairs_out_of_order(table, label, "multi", RESOLVED_ATE_M) == []


@pytest.mark.xfail(strict=False, reason="orb-stereo's and kiss-icp's ATEs of 1.4-2.3 cm are below what the "
                   "multi-view depth resolves: on 4300 their AbsRel lies within 5e-5 of ground truth's, on "
                   "either side by CPU (RESOLVED_ATE_M)")
@pytest.mark.parametrize("label", SEQUENCES)
def test_multi_view_depth_follows_every_3x_trajectory_error(table, label):
    # Issue 17's criterion as it is written: every pair whose ATEs differ 3x, ground truth
    # (ATE 0) against orb-stereo and kiss-icp included.
    assert _pairs_out_of_order(table, label, "multi") == []


@pytest.mark.parametrize("label", SEQUENCES)
def test_single_view_depth_does_not_see_the_poses(table, label):
    # The one-way exchange: the single-view branch gets no multi-view feature, so its
    # depth is the same under every pose source, to the last bit.
    values = {table.cells[(label, s)].abs_rel("single") for s in SOURCES}
    assert len(values) == 1, values
