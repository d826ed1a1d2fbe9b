"""Checkpoints: the released AFNet KITTI weights, and our own.

`load_official_checkpoint(path)` imports the authors' ``model_kitti.pth``
(a plain state dict of their ``networks.MVS2D``) into our `AFNet`. Our module
tree is organised differently (one `DepthBranch` class for both branches, no
``_2`` copies), so keys are translated by `official_key`, a fixed list of
prefix rules. Every released tensor is either mapped onto one of ours or named
in `UNUSED_OFFICIAL_TENSORS` with the reason the forward pass does not need it;
anything else, any tensor of ours the file lacks, and any shape disagreement
raise `CheckpointError` naming the tensor.

`save_checkpoint` / `load_checkpoint` write and read our own format: a dict
with the config as a plain dict, the source selection the model was trained with
(`AFNet.sources`; a checkpoint written before it had its own key keeps the value in
its config as source_min_baseline, which loads the same) and the state dict in our
key layout. Files are
read with ``torch.load(weights_only=True)``: tensors and plain containers only,
never pickled code.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import torch

from afmap_core.errors import CheckpointError
from configs.loading import validate
from configs.model import LEGACY_SOURCE_KEY, ModelConfig
from configs.run import REPO, DepthStageConfig, resolve_checkpoint  # noqa: F401 (re-exported)
from configs.sources import SourceSelection

from .model import AFNet

FORMAT = "afmap-afnet"
FORMAT_VERSION = 1

#: Released tensors the forward pass does not use: (key prefix, why).
UNUSED_OFFICIAL_TENSORS: tuple[tuple[str, str], ...] = (
    ("base_model.", "the same ConvNeXt module as feature.base_model.*, saved a second time under the "
                    "MVS2D attribute that holds it; must equal its feature.base_model.* twin"),
    ("feature.base_model.norm.", "ConvNeXt classification LayerNorm, never called by forward_features"),
    ("feature.base_model.head.", "ConvNeXt ImageNet classifier (1000 classes), never called"),
    ("conv_up_2.", "second learned upsampler, defined but unused: the release upsamples both branches with conv_up"),
    ("conv_up_3.", "third learned upsampler (99 input channels), defined but unused in the released forward"),
)

_BRANCHES = {
    "multi_branch": {"decoder": "temp", "exchange": "feature_residual_mvs", "head": "conv_out_1",
                     "regressor": "depth_regressor"},
    "single_branch": {"decoder": "temp_2", "exchange": "feature_residual_mono", "head": "conv_out_2",
                      "regressor": "depth_regressor_2"},
}
_PREFIXES = (
    ("backbone.", "feature.base_model."),
    ("matching.", "feature."),
    ("cost_volume.reduce.", "cost_downsample."),
    ("cost_pyramid.", "cost_multiscale."),
    ("upsampler.layers.", "conv_up."),
)


def official_key(key: str) -> str | None:
    """Released-checkpoint name of one of our state-dict keys (None: ours only, e.g. the AF module)."""
    if key == "depth_anchors":
        return "depth_expectation_anchor"
    for ours, theirs in _PREFIXES:
        if key.startswith(ours):
            return theirs + key[len(ours):]
    m = re.match(r"^(multi_branch|single_branch)\.(\w+)\.(.*)$", key)
    if not m:
        return None
    names, part, rest = _BRANCHES[m.group(1)], m.group(2), m.group(3)
    if part == "decoder":
        # Our stage k is the release's decoder pair (2k: reduce, 2k+1: fuse with its 1x1 'conv_1').
        s = re.match(r"^stages\.(\d+)\.(reduce|fuse)\.(conv|project)\.(.*)$", rest)
        k, which, conv, leaf = int(s.group(1)), s.group(2), s.group(3), s.group(4)
        index = 2 * k + (which == "fuse")
        return f"{names['decoder']}.{index}.{'conv' if conv == 'conv' else 'conv_1'}.conv.{leaf}"
    if part == "head":
        rest = re.sub(r"^down\.(\d+)\.", r"conv_\1.", rest)
        rest = re.sub(r"^up\.(\d+)\.", r"deconv_\1.", rest)
        return f"{names['head']}.{rest}"
    if part == "regressor":
        return f"{names['regressor']}.{rest.removeprefix('layers.')}"
    return f"{names[part]}.{rest}"


def unused_reason(official: str) -> str | None:
    """Why a released tensor is not used (None if it is used)."""
    for prefix, reason in UNUSED_OFFICIAL_TENSORS:
        if official.startswith(prefix):
            return reason
    return None


NOT_A_CHECKPOINT = "not an afmap or AFNet checkpoint"
_EXPECTED = "expected a file written by 'afmap train' or the released AFNet model_kitti.pth"


def _read(path: str | Path) -> dict:
    """The payload of a torch file, read weights-only: tensors and plain containers only.

    Anything else (another file kind, a truncated file, pickled code) is a
    CheckpointError "not an afmap or AFNet checkpoint" saying why; pickled objects
    are never loaded, whatever the file says.
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"{path}: is a folder; expected a checkpoint file")
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: {NOT_A_CHECKPOINT}: the file is empty; {_EXPECTED}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any failure of an untrusted file is the same error
        import pickle

        # torch's own message advises loading with pickling allowed: never pass that on.
        if isinstance(exc, pickle.UnpicklingError) and "weights" in str(exc).lower():
            why = ("it holds pickled objects other than tensors and plain containers, which "
                   "afmap never loads (checkpoints are read weights-only)")
        else:
            why = f"it is not a readable torch file ({type(exc).__name__})"
        raise CheckpointError(f"{path}: {NOT_A_CHECKPOINT}: {why}; {_EXPECTED}") from None


def _official_state(payload) -> dict | None:
    """The state dict of a released-AFNet-style payload, or None if it is not one."""
    if isinstance(payload, dict) and isinstance(payload.get("state_dict"), dict):
        payload = payload["state_dict"]
    if not isinstance(payload, dict) or not payload:
        return None
    keys = [k.removeprefix("module.") if isinstance(k, str) else None for k in payload]
    if None in keys or not all(isinstance(v, torch.Tensor) for v in payload.values()):
        return None
    return payload if any(k.startswith("feature.") or k == "depth_expectation_anchor"
                          for k in keys) else None


def detect_format(path: str | Path) -> str:
    """'afmap' (written by `save_checkpoint`) or 'official' (the released state dict).

    CheckpointError "not an afmap or AFNet checkpoint" for any other file.
    """
    payload = _read(path)
    if isinstance(payload, dict) and payload.get("format") == FORMAT:
        return "afmap"
    if _official_state(payload) is not None:
        return "official"
    raise CheckpointError(f"{path}: {NOT_A_CHECKPOINT}: a torch file, but neither an afmap "
                          f"checkpoint (no format {FORMAT!r}) nor AFNet's state dict of "
                          f"tensors; {_EXPECTED}")


def _check_and_load(model: AFNet, state: dict[str, torch.Tensor], source: str) -> None:
    """Strict load: every model tensor present with its shape, nothing unknown left over."""
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    if missing:
        raise CheckpointError(f"{source}: missing {len(missing)} tensor(s), first {missing[0]!r}"
                              + (f" (also {missing[1:4]})" if len(missing) > 1 else ""))
    extra = [k for k in state if k not in expected]
    if extra:
        raise CheckpointError(f"{source}: unexpected tensor(s) the model does not have, first {extra[0]!r}"
                              + (f" (also {extra[1:4]})" if len(extra) > 1 else ""))
    for k, v in expected.items():
        if not isinstance(state[k], torch.Tensor):
            raise CheckpointError(f"{source}: entry {k!r} is a {type(state[k]).__name__}, not a tensor")
        if tuple(state[k].shape) != tuple(v.shape):
            raise CheckpointError(f"{source}: tensor {k!r} has shape {tuple(state[k].shape)}, "
                                  f"the model expects {tuple(v.shape)}")
    # A diverged training saves NaN weights, which give all-zero depth and NaN confidences.
    bad = [k for k in expected if state[k].is_floating_point()
           and not bool(torch.isfinite(state[k]).all())]
    if bad:
        raise CheckpointError(f"{source}: {len(bad)} tensor(s) hold NaN or infinite values, "
                              f"first {bad[0]!r}; expected finite weights (a training that "
                              "diverged? use an earlier checkpoint)")
    model.load_state_dict(state, strict=True)


def official_state_to_ours(official: dict[str, torch.Tensor], model: AFNet, source: str = "checkpoint") -> dict:
    """Translate a released state dict to our key layout for ``model``; raises CheckpointError."""
    if official and all(k.startswith("module.") for k in official):  # saved from DistributedDataParallel
        official = {k[len("module."):]: v for k, v in official.items()}
    bad = next((k for k, v in official.items() if not isinstance(v, torch.Tensor)), None)
    if bad is not None:
        raise CheckpointError(f"{source}: {NOT_A_CHECKPOINT}: entry {bad!r} is a "
                              f"{type(official[bad]).__name__}, not a tensor")
    ours_of = {}
    for key in model.state_dict():
        theirs = official_key(key)
        if theirs is not None:
            ours_of[theirs] = key
    state: dict[str, torch.Tensor] = {}
    for theirs, tensor in official.items():
        if theirs in ours_of:
            state[ours_of[theirs]] = tensor
        elif unused_reason(theirs) is None:
            raise CheckpointError(f"{source}: tensor {theirs!r} is neither used by our AFNet nor listed "
                                  f"as unused (not the released AFNet KITTI layout?)")
    for theirs, tensor in official.items():
        if theirs.startswith("base_model."):
            twin = official.get("feature." + theirs)
            if twin is None or twin.shape != tensor.shape or not torch.equal(twin, tensor):
                raise CheckpointError(f"{source}: tensor {theirs!r} should duplicate 'feature.{theirs}' "
                                      f"(one shared module saved twice) but differs from it")
    missing = [theirs for theirs, ours in ours_of.items() if theirs not in official]
    if missing:
        raise CheckpointError(f"{source}: released tensor {missing[0]!r} missing from the checkpoint"
                              + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    # Our fusion module (AF) has no released counterpart: keep its initialisation.
    for key, value in model.state_dict().items():
        if official_key(key) is None:
            state[key] = value
    return state


def load_official_checkpoint(path: str | Path, config: ModelConfig | None = None,
                             fusion: str = "rule") -> AFNet:
    """Import the released AFNet KITTI checkpoint -> AFNet in eval mode.

    config: the architecture (default: the released one, ModelConfig() with
    ``fusion``). The release has no AF module, so the default fusion is the
    parameter-free "rule"; with fusion "af" the AF module keeps its fresh
    initialisation (to be trained on top of the released branches).
    A config whose depth range differs from the release's 1..60 m (e.g. max_depth
    80 for the KITTI protocol) gets that range's anchors and cost-volume planes
    instead of the released anchors: no weight changes shape, but the released
    weights were trained for 1..60 m, so its depths are those of a fine-tuning start.
    """
    if config is None:
        config = ModelConfig(fusion=fusion)
    model = AFNet(config)
    official = _read(path)
    if not isinstance(official, dict):
        raise CheckpointError(f"{path}: expected a state dict, got {type(official).__name__}")
    if "state_dict" in official and isinstance(official["state_dict"], dict):
        official = official["state_dict"]
    state = official_state_to_ours(official, model, str(path))
    anchors = state.get("depth_anchors")
    if isinstance(anchors, torch.Tensor) and anchors.shape == model.depth_anchors.shape:
        released = (float(anchors[0]), float(anchors[-1]))
        wanted = (float(model.depth_anchors[0]), float(model.depth_anchors[-1]))
        if not np.allclose(released, wanted, rtol=1e-4):
            state["depth_anchors"] = model.depth_anchors.clone()
    _check_and_load(model, state, str(path))
    return model.eval()


def save_checkpoint(model: AFNet, path: str | Path, extra: dict | None = None) -> None:
    """Write our checkpoint: {format, version, config (plain dict), sources, state_dict, extra}."""
    payload = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "config": model.config.model_dump(mode="json"),
        "sources": model.sources.model_dump(mode="json"),
        "state_dict": model.state_dict(),
        "extra": extra or {},
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)


def load_checkpoint(path: str | Path) -> tuple[AFNet, dict]:
    """Read a checkpoint written by `save_checkpoint` -> (AFNet in eval mode, extra)."""
    payload = _read(path)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an afmap AFNet checkpoint (no format {FORMAT!r}); "
                              f"for the released weights use load_official_checkpoint")
    if payload.get("version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {payload.get('version')}, "
                              f"this code reads version {FORMAT_VERSION}")
    for key in ("config", "state_dict"):
        if not isinstance(payload.get(key), dict):
            raise CheckpointError(f"{path}: afmap checkpoint without its {key!r} mapping; "
                                  "the file is damaged: write it again with 'afmap train'")
    stored = dict(payload["config"])
    sources = payload.get("sources")
    if LEGACY_SOURCE_KEY in stored:  # written before SourceSelection: the same policy
        legacy = stored.pop(LEGACY_SOURCE_KEY)
        sources = {"min_baseline": legacy} if sources is None else sources
    config = ModelConfig.from_dict(stored, source=f"{path} (stored config)")
    model = AFNet(config, validate(SourceSelection, sources or {}, f"{path} (stored sources)",
                                   "source selection"))
    _check_and_load(model, payload["state_dict"], str(path))
    return model.eval(), payload.get("extra", {})


# ------------------------------------------------------------------ by a run's config
LEARNED_FUSIONS = ("af", "guided")


def load_depth_model(cfg: DepthStageConfig, device: torch.device):
    """The AFNet of `cfg.checkpoint` in eval mode on `device`, with the fusion and the
    source selection asked for (`cfg.sources`; None keeps the checkpoint's)."""

    path = resolve_checkpoint(cfg.checkpoint)
    if path.is_dir():
        raise CheckpointError(f"{path}: is a folder; expected a checkpoint file (a .pt of "
                              "'afmap train' or the released model_kitti.pth)")
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found; train one with 'afmap train' "
                              "or give the released model_kitti.pth with checkpoint_format official")
    fmt = cfg.checkpoint_format
    if fmt == "auto":
        fmt = detect_format(path)
    if fmt == "official":
        if cfg.fusion in LEARNED_FUSIONS:
            raise CheckpointError(f"{path}: the released checkpoint has no trained {cfg.fusion!r} "
                                  "fusion module; use fusion 'rule' (its default) or 'none'")
        fusion = "rule" if cfg.fusion in ("checkpoint", "rule") else cfg.fusion
        model = load_official_checkpoint(path, fusion=fusion)
    else:
        model, _ = load_checkpoint(path)
        if cfg.fusion not in ("checkpoint", model.config.fusion):
            if cfg.fusion in LEARNED_FUSIONS:
                # A fresh learned fusion would blend the branches at random.
                raise CheckpointError(
                    f"{path}: the checkpoint's fusion is {model.config.fusion!r}; it carries no "
                    f"trained {cfg.fusion!r} module. Use 'checkpoint', 'rule' or 'none'")
            # Same branches, another fusion: keep every tensor but the fusion module's.
            new = AFNet(model.config.model_copy(update={"fusion": cfg.fusion}), model.sources)
            state = {k: v for k, v in model.state_dict().items() if not k.startswith("fusion.")}
            missing, unexpected = new.load_state_dict(state, strict=False)
            if any(not k.startswith("fusion.") for k in missing) or unexpected:
                raise CheckpointError(f"{path}: cannot switch fusion to {cfg.fusion!r}")
            model = new
    if cfg.sources is not None:
        model.sources = cfg.sources
    model.use_pose_correction = cfg.pose_correction
    return model.to(device).eval()
