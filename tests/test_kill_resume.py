"""kill -9 at a point of a run, run the same command again: the outputs of an uninterrupted run.

The harness is benchmarks/kill_resume.py's (what a killed process is, where it is killed,
what the rerun must give); the test kills at two points drawn with a fixed seed, the
benchmark at ten, and records the result.
"""
from __future__ import annotations

import pytest

from benchmarks.kill_resume import draw_points, kill_and_resume, uninterrupted_run

#: Minutes-scale module: left out of the fast tier (`make test-fast`).
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    return uninterrupted_run(tmp_path_factory.mktemp("kill"))


@pytest.mark.parametrize("point", draw_points(2, seed=22), ids=lambda p: f"{p[0]}-{p[3]}")
def test_kill_9_then_rerun_gives_the_uninterrupted_outputs(setup, point, tmp_path):
    seq, ckpt, ref = setup
    assert kill_and_resume(seq, ckpt, ref, tmp_path / "run", point) == []
