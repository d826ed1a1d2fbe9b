"""The process's thread budget (afmap_core.threads): OMP_NUM_THREADS, which torch follows, also
caps the threads of the renderer, the ray caster and kiss-icp, so that processes that share a
machine (pytest-xdist's workers, Ray tasks, the world generator's processes) do not
oversubscribe it."""
from __future__ import annotations

import os

import pytest

from afmap_core.threads import cpu_threads, set_cpu_threads, usable_cores


@pytest.mark.parametrize("value, expected", [("1", 1), ("3", 3), (" 2 ", 2), ("0", None),
                                             ("", None), ("two", None), ("-1", None)])
def test_budget_is_omp_num_threads_when_it_is_a_positive_count(monkeypatch, value, expected):
    monkeypatch.setenv("OMP_NUM_THREADS", value)
    assert cpu_threads() == (expected or usable_cores())


def test_budget_without_the_variable_is_every_core_it_may_use(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert cpu_threads() == usable_cores() == len(os.sched_getaffinity(0))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})  # as `taskset -c 0` gives
    assert cpu_threads() == 1


def test_set_budget_is_read_back(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "5")
    set_cpu_threads(0)
    assert cpu_threads() == 1 and os.environ["OMP_NUM_THREADS"] == "1"


def test_renderer_and_kiss_icp_take_the_budget(monkeypatch):
    from configs.poses import KissIcpSourceConfig
    from pipeline.data.synth.render import Renderer
    from pipeline.data.synth.world import build_world
    from configs.synth import SynthConfig
    from slam_adapters.lidar_odometry import KissIcpSource

    world = build_world(SynthConfig(seed=3, frames=2, width=96, height=32, cameras=(2,)))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    with Renderer(world) as one:
        assert one._pool is None  # shading on the calling thread
    assert KissIcpSource(KissIcpSourceConfig())._kiss_config().registration.max_num_threads == 1
    assert KissIcpSource(KissIcpSourceConfig(max_threads=3))._kiss_config() \
        .registration.max_num_threads == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    with Renderer(world) as two:
        assert two._pool is not None and two._pool._max_workers == 2
