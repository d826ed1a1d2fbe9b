"""Weight transfer: a training run that starts from another run's checkpoint (`init_from`).

`init_from(model, model_cfg, path)` copies the weights of the afnet.checkpoint file `path`
into `model` (an AFNet of `model_cfg`, still untrained) and says what the run's summary
records of it; `total_training_s(summary)` adds up the training seconds of that chain of
runs. Tensors cross this boundary only as the two models' state dicts (the network's own
shapes; nothing here reads images, poses or depth).
"""
from __future__ import annotations

from pathlib import Path

from afmap_core.errors import CheckpointError
from afmap_core.provenance import file_sha256
from afnet.checkpoint import load_checkpoint
from afnet.model import AFNet
from configs.model import ModelConfig

#: Model config keys that set no weight's shape, so a run may change them over its
#: checkpoint: the depth range sets the anchors and the cost-volume planes (then this
#: config's, not the checkpoint's), the exchange's direction another input to the same
#: weights; a fusion or pose correction the checkpoint lacks is trained from scratch.
FREE_KEYS = frozenset({"fusion", "min_depth", "max_depth", "exchange", "pose_correction"})
#: Tensors that may be missing from the checkpoint (trained from scratch).
NEW_PARTS = ("fusion.", "pose_correction.")


def total_training_s(summary: dict) -> float | None:
    """Training seconds behind a checkpoint: its run's wall time plus, through init_from,
    every run it was built on (None when a run in the chain did not record its time)."""
    own = summary.get("wall_time_s")
    init = summary.get("init_from")
    if own is None:
        return None
    if not init:
        return float(own)
    prior = init.get("total_training_s", init.get("wall_time_s"))
    return None if prior is None else float(own) + float(prior)


def init_from(model: AFNet, model_cfg: ModelConfig, path: str | Path) -> dict:
    """Start `model` (of `model_cfg`) from the weights of the checkpoint `path` -> what the
    summary records of it (path, sha256, its fusion and depth range, steps, training time).

    Every tensor but the fusion module's and the pose correction's must fit; the fusion's
    are taken only when the checkpoint's fusion is the same kind, the depth anchors only
    when its depth range is the same. CheckpointError otherwise."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: init_from checkpoint not found (train that run first, "
                              "e.g. configs/train_cpu.yaml before configs/train_cpu_fusion.yaml)")
    init, extra = load_checkpoint(path)
    ours, theirs = model_cfg.model_dump(), init.config.model_dump()
    differ = sorted(k for k in ours if k not in FREE_KEYS and ours[k] != theirs.get(k))
    if differ:
        raise CheckpointError(f"{path}: init_from checkpoint is of another model configuration "
                              f"(differs in {differ})")
    same_fusion = init.config.fusion == model_cfg.fusion
    same_range = (init.config.min_depth, init.config.max_depth) == (model_cfg.min_depth,
                                                                    model_cfg.max_depth)
    state = {k: v for k, v in init.state_dict().items()
             if (same_fusion or not k.startswith("fusion.")) and (same_range or k != "depth_anchors")
             and (model_cfg.pose_correction or not k.startswith("pose_correction."))}
    missing, unexpected = model.load_state_dict(state, strict=False)
    if unexpected or any(not k.startswith(NEW_PARTS) and k != "depth_anchors" for k in missing):
        raise CheckpointError(f"{path}: init_from tensors do not fit the model "
                              f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    summary = extra.get("train_summary", {})
    return {"path": str(path), "sha256": file_sha256(path), "fusion": init.config.fusion,
            "fusion_loaded": same_fusion, "depth_range": [init.config.min_depth, init.config.max_depth],
            "steps": summary.get("steps"), "wall_time_s": summary.get("wall_time_s"),
            "total_training_s": total_training_s(summary)}
