"""Ray plumbing of the commands that run on Ray (`afmap batch`, `afmap table --ray`,
`afmap noise-bench --ray`): how to reach Ray and what a worker process keeps.

    RayOptions / ray_options(...)   the Ray options of a command line (address, CPUs and
                                     GPUs a task, local workers, retries)
    ray_session(options)             Ray connected: the caller's, a cluster's (checked to
                                     answer first), or a local one started and shut down here
    worker_model(cfg, device, ...)   a worker process's depth models, loaded once each (by
                                     checkpoint file, format, fusion, sources and device) and
                                     handed to every later task of that process

Ray itself is imported inside ray_session: a command's --help imports this module for its
options without loading Ray.
"""
from __future__ import annotations

import contextlib
import os
import socket
import time
from dataclasses import dataclass

from afmap_core.errors import ConfigError
from configs.run import resolve_checkpoint


@dataclass
class RayOptions:
    """How the batch uses Ray.

    address: an existing cluster ("HOST:PORT", "auto", "ray://HOST:PORT"); None reads
    RAY_ADDRESS, and without it a local Ray is started in this process.
    workers: concurrent runs of a local Ray (it gets workers x cpus_per_run CPUs);
    None = as many as this machine's CPUs allow. Ignored on a cluster.
    retries: how often Ray reruns a task whose worker process died (the rerun resumes
    the run's folder); 0 reports the run as failed at once.
    """

    address: str | None = None
    cpus_per_run: float = 1.0
    gpus_per_run: float = 0.0
    workers: int | None = None
    retries: int = 1


def ray_options(*, ray: bool, address: str | None, cpus_per_run: float, gpus_per_run: float,
                workers: int | None, retries: int) -> RayOptions | None:
    """RayOptions from a command's Ray options (pipeline.cli.options' --ray, --address,
    --cpus-per-run, --gpus-per-run, --workers, --retries), or None for the sequential path
    (neither ray nor an address)."""
    if not (ray or address):
        return None
    if cpus_per_run <= 0 or gpus_per_run < 0 or retries < 0:
        raise ConfigError("--cpus-per-run must be > 0, --gpus-per-run and --retries >= 0")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: expected at least 1")
    resolved = address or os.environ.get("RAY_ADDRESS")
    if resolved:
        _check_reachable(resolved)  # before any sequence is opened or generated
    return RayOptions(address=address, cpus_per_run=cpus_per_run, gpus_per_run=gpus_per_run,
                      workers=workers, retries=retries)


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A one-line ConfigError unless something listens at HOST:PORT (ray.init would
    otherwise retry for minutes)."""
    if address in ("auto", "local"):
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--address {address!r}: expected HOST:PORT of a Ray head node "
                          "(e.g. 10.0.0.5:6379), 'auto' or ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ConfigError(f"--address {address}: no Ray cluster answers there ({reason}); start "
                          "one with 'ray start --head' or leave out --address for a local Ray"
                          ) from None


@contextlib.contextmanager
def ray_session(options: RayOptions):
    """Ray connected for the batch: the caller's, a cluster's, or a local one started here
    (and shut down at the end)."""
    try:
        import ray
    except ImportError:
        raise ConfigError("Ray is not installed; install afmap with the 'batch' extra "
                          "(pip install -e '.[batch]')") from None
    t0 = time.perf_counter()
    if ray.is_initialized():
        yield ray, 0.0
        return
    address = options.address or os.environ.get("RAY_ADDRESS") or None
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    quiet = {"include_dashboard": False, "log_to_driver": False, "logging_level": "warning"}
    if address:
        _check_reachable(address)
        try:
            ray.init(address=address, **quiet)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(f"--address {address}: cannot join the Ray cluster: {first}") from None
    else:
        cpus = os.cpu_count() or 1
        workers = options.workers or max(1, int(cpus // options.cpus_per_run))
        ray.init(address="local", num_cpus=workers * options.cpus_per_run,
                 _system_config={"enable_metrics_collection": False}, **quiet)
    try:
        yield ray, time.perf_counter() - t0
    finally:
        ray.shutdown()


#: The models this worker process has loaded: key -> eval-mode AFNet.
_MODELS: dict = {}


def _model_key(cfg, device) -> tuple:
    path = resolve_checkpoint(cfg.checkpoint)
    st = path.stat() if path.is_file() else None
    return (str(path.resolve()), st and st.st_mtime_ns, st and st.st_size,
            cfg.checkpoint_format, cfg.fusion,
            cfg.sources, str(device))


def worker_model(cfg, device, note: dict, load):
    """The model of DepthStageConfig `cfg` on `device`, loaded by `load` the first time
    in this process and kept; note gets model_load_s and model_cached."""
    key = _model_key(cfg, device)
    t0 = time.perf_counter()
    note["model_cached"] = key in _MODELS
    if key not in _MODELS:
        _MODELS[key] = load(cfg, device)
    note["model_load_s"] = time.perf_counter() - t0
    return _MODELS[key]
