"""`Trainer`: one training run of AFNet, resumable, single- or multi-process.

run() reads as the steps: prepare data (training_data), build model and optimiser, resume,
train with periodic validation and checkpoints, write the final checkpoint and
a summary. Outputs in `out_dir`:

    last.pt            training checkpoint (atomic; resumable)
    model.pt           the model alone (afnet.checkpoint format) at the end
    metrics.csv        one row per validation: step, losses, AbsRel per branch
    curves.png         training and validation curves
    config.yaml        the effective config
    summary.json       steps, wall time, per-step time, final validation metrics
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from afmap_core.atomic import atomic_path, write_json, write_text
from afmap_core.device import resolve_device
from afmap_core.errors import CheckpointError, ConfigError
from afmap_core.provenance import code_version, file_sha256
from afnet.checkpoint import load_checkpoint, save_checkpoint
from afnet.geometry import relative_poses
from afnet.loss import afnet_loss
from afnet.model import AFNet, use_channels_last
from afnet.photometric import photometric_loss
from afnet.pose_correction import pose_loss
from afnet.precision import inference_precision
from configs.model import BRANCHES, LEGACY_SOURCE_KEY
from configs.train import TrainConfig
from pipeline.training.appearance import randomise
from pipeline.training.augment import greyscale, photometric
from pipeline.training.budget import Budget, MinutesOneCycle
from pipeline.training.engine import (augment_poses, global_batch_indices, init_distributed,
                                      load_training_checkpoint, normalise, prepare_batch,
                                      save_training_checkpoint, scale_worlds)
from pipeline.training.samples import LoadedSequence, WindowDataset, mirror
from pipeline.training.training_data import TrainingData, prepare_training_data
from pipeline.training.validation import validate


def true_relative_poses(E_input: torch.Tensor, E_true: torch.Tensor) -> torch.Tensor:
    """The relative poses T_src_ref (B, S, 4, 4) that AFNet-Pose should predict: the true
    ones, and the identity for an ID sample (its sources are the reference's image, with the
    reference's pose, augment_poses)."""
    T = relative_poses(E_true)
    ident = (E_input[:, 1:] == E_input[:, :1]).flatten(2).all(-1)          # (B, S)
    eye = torch.eye(4, dtype=T.dtype, device=T.device).expand_as(T)
    return torch.where(ident[..., None, None], eye, T)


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


class Trainer:
    def __init__(self, cfg: TrainConfig, out_dir: str | Path | None = None, resume: bool = True,
                 progress: bool = True, stop_after: int | None = None):
        """stop_after: end this process after that many steps (an interruption on
        purpose, for tests and for sharing a machine); a later run resumes."""
        self.cfg = cfg
        self.stop_after = stop_after
        self.model_cfg = cfg.model_config_resolved()
        if cfg.optim.fusion_steps and self.model_cfg.fusion not in ("af", "guided"):
            raise ConfigError(f"optim.fusion_steps = {cfg.optim.fusion_steps} trains the fusion module, "
                              f"but model fusion {self.model_cfg.fusion!r} has none (use 'af' or 'guided')")
        self.out_dir = Path(out_dir or cfg.out_dir)
        self.resume = resume
        self.progress = progress
        self.device = resolve_device(cfg.device)
        inference_precision(self.device, cfg.precision)  # fp16 on a CPU: fails before any work
        #: fp16 needs its gradients scaled (bf16 and fp32 do not): a no-op unless enabled.
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=cfg.precision == "fp16")
        self.dist = init_distributed(self.device)
        #: The code that trains: taken now, so that edits made while a long run
        #: goes on are not credited to it (a resumed run keeps its first version).
        self.code_version = code_version()
        if cfg.threads:
            torch.set_num_threads(cfg.threads)

    # ------------------------------------------------------------------ steps
    def run(self) -> dict:
        data = self.prepare_data()
        self._build(len(data.train))
        start = self._resume()
        self._write_config()
        self._run_t0 = time.time()
        final_val = self._train(data.train, data.val, start)
        wall = time.time() - self._run_t0
        return self._finish(final_val, wall, start)

    def prepare_data(self) -> TrainingData:
        """This run's data (training_data.prepare_training_data, in this process group);
        keeps its real drives' held-back frames for validation and the colour statistics
        of the appearance randomisation's real frames."""
        data = prepare_training_data(self.cfg, self.dist, self.progress)
        self.real_val = data.real_val
        self.colour_reference = data.colour_reference
        return data

    def _build(self, n_train: int) -> None:
        torch.manual_seed(self.cfg.seed)
        self.model = AFNet(self.model_cfg, self.cfg.sources).to(self.device)
        self.init_info = self._init_from() if self.cfg.init_from else None
        if self.cfg.channels_last:
            use_channels_last(self.model)
        if self.cfg.optim.fusion_steps:
            # Stage 1 leaves the fusion out; DDP must not wait for its gradients.
            self.model.skip_fusion = True
            for p in self.model.fusion.parameters():
                p.requires_grad_(False)
        self.ddp = None
        if self.dist.world > 1:
            self.ddp = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=False)
        o = self.cfg.optim
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=o.max_lr,
                                           weight_decay=o.weight_decay)
        if o.schedule == "minutes":
            self.scheduler = MinutesOneCycle(self.optimizer, o.max_lr, o.pct_start)
        else:
            self.scheduler = torch.optim.lr_scheduler.OneCycleLR(
                self.optimizer, max_lr=o.max_lr, total_steps=o.steps, pct_start=o.pct_start,
                anneal_strategy=o.anneal_strategy, cycle_momentum=o.cycle_momentum
            ) if o.steps else None
        self.fusion_optimizer = self.fusion_scheduler = None
        if o.fusion_steps:
            self.fusion_optimizer = torch.optim.AdamW(self.model.fusion.parameters(), lr=o.fusion_max_lr,
                                                      weight_decay=o.weight_decay)
            self.fusion_scheduler = torch.optim.lr_scheduler.OneCycleLR(
                self.fusion_optimizer, max_lr=o.fusion_max_lr, total_steps=o.fusion_steps,
                pct_start=o.pct_start)
        self.n_train = n_train

    def _init_from(self) -> dict:
        """Start from the weights of cfg.init_from -> what the summary records of it."""

        path = Path(self.cfg.init_from)
        if not path.is_file():
            raise CheckpointError(f"{path}: init_from checkpoint not found (train that run first, "
                                  "e.g. configs/train_cpu.yaml before configs/train_cpu_fusion.yaml)")
        init, extra = load_checkpoint(path)
        ours, theirs = self.model_cfg.model_dump(), init.config.model_dump()
        # The depth range sets the anchors and the cost-volume planes, not the shape of any
        # weight: a run may widen it (the anchors are then this config's, not the checkpoint's).
        # Nor does the exchange's direction (the same weights, another input to one of them).
        free = {"fusion", "min_depth", "max_depth", "exchange", "pose_correction"}
        differ = sorted(k for k in ours if k not in free and ours[k] != theirs.get(k))
        if differ:
            raise CheckpointError(f"{path}: init_from checkpoint is of another model configuration "
                                  f"(differs in {differ})")
        same_fusion = init.config.fusion == self.model_cfg.fusion
        same_range = (init.config.min_depth, init.config.max_depth) == (self.model_cfg.min_depth,
                                                                         self.model_cfg.max_depth)
        state = {k: v for k, v in init.state_dict().items()
                 if (same_fusion or not k.startswith("fusion.")) and (same_range or k != "depth_anchors")
                 and (self.model_cfg.pose_correction or not k.startswith("pose_correction."))}
        missing, unexpected = self.model.load_state_dict(state, strict=False)
        new_parts = ("fusion.", "pose_correction.")  # trained from scratch where missing
        if unexpected or any(not k.startswith(new_parts) and k != "depth_anchors" for k in missing):
            raise CheckpointError(f"{path}: init_from tensors do not fit the model "
                                  f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
        summary = extra.get("train_summary", {})
        return {"path": str(path), "sha256": file_sha256(path), "fusion": init.config.fusion,
                "fusion_loaded": same_fusion, "depth_range": [init.config.min_depth, init.config.max_depth],
                "steps": summary.get("steps"), "wall_time_s": summary.get("wall_time_s"),
                "total_training_s": total_training_s(summary)}

    #: Training seconds of the processes before this one (a resumed run), None when a
    #: resumed checkpoint predates their recording.
    wall_before: float | None = 0.0

    def _resume(self) -> int:
        path = self.out_dir / "last.pt"
        if not (self.resume and path.exists()):
            return 0
        state = load_training_checkpoint(path)
        stored = {k: v for k, v in (state.get("model_config") or {}).items() if k != LEGACY_SOURCE_KEY}
        if stored != self.model_cfg.model_dump(mode="json"):
            raise CheckpointError(f"{path}: this training checkpoint is of another model "
                                  "configuration than the config asks for; use another out_dir "
                                  "or --no-resume")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.scheduler is not None:
            self.scheduler.load_state_dict(state["scheduler"])
        # Before the fusion stage has begun its optimiser is untouched: keep the
        # one built from this config (so fusion_steps may change until then).
        if (self.fusion_optimizer is not None and "fusion_optimizer" in state
                and int(state["step"]) > self.cfg.optim.steps):
            self.fusion_optimizer.load_state_dict(state["fusion_optimizer"])
            self.fusion_scheduler.load_state_dict(state["fusion_scheduler"])
        self.history = state.get("history", [])
        self.code_version = state.get("code_version", self.code_version)
        before = state.get("wall_time_s")
        self.wall_before = None if before is None else float(before)
        return int(state["step"])

    def _write_config(self) -> None:
        if self.dist.main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            data = self.cfg.model_dump(mode="json")
            data["model"] = self.model_cfg.model_dump(mode="json")
            write_text(self.out_dir / "config.yaml", yaml.safe_dump(data, sort_keys=False))

    # ------------------------------------------------------------------ loop
    def _train(self, data: WindowDataset, val: list[LoadedSequence], start: int) -> dict:
        from tqdm import tqdm

        cfg, o = self.cfg, self.cfg.optim
        if not hasattr(self, "history"):
            self.history = []
        net = self.ddp or self.model
        stand_in = bool(o.fusion_steps) and o.stage1_fused_term == "geometric_mean"
        fused_weight = 0.0 if self.model_cfg.fusion == "none" or (o.fusion_steps and not stand_in) else 1.0
        model_depth_range = ((self.model_cfg.min_depth, self.model_cfg.max_depth)
                             if cfg.loss_in_model_depth_range else None)
        total = o.total_steps
        bar = tqdm(range(start, total), initial=start, total=total, desc="train",
                   disable=not (self.progress and self.dist.main), dynamic_ncols=True)
        running = None
        val_result = {}
        self.step_times, self.stage_of_step = [], []
        self.stopped = None
        budget = Budget(o, 0.0 if self.wall_before is None else self.wall_before, self._run_t0,
                        self.dist.world)
        done = saved = start
        for step in bar:
            if self.stop_after is not None and step - start >= self.stop_after:
                break
            elapsed = budget.elapsed_s()
            self.stopped = budget.check(step, elapsed)
            if self.stopped:
                break
            if o.schedule == "minutes":
                self.scheduler.set_progress(budget.progress(step, elapsed))
            t0 = time.time()
            fusion_stage = step >= o.steps
            if fusion_stage:
                net = self._enter_fusion_stage()
            else:
                self.model.train()
                if o.freeze_norm_statistics:
                    for m in self.model.modules():
                        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                            m.eval()
            idx = global_batch_indices(len(data), o.batch_size * self.dist.world, step, cfg.seed)
            mine = idx[self.dist.rank::self.dist.world]
            batch = torch.utils.data.default_collate([data[int(i)] for i in mine])
            b = prepare_batch(batch, self.model_cfg, self.device)
            rng = np.random.default_rng([cfg.seed, step, self.dist.rank])
            gen = torch.Generator(device="cpu").manual_seed(int(rng.integers(2**31)))
            images01 = b["images01"]
            if cfg.augment.appearance.prob > 0:
                looks = torch.Generator(device="cpu").manual_seed(int(rng.integers(2**31)))
                images01 = randomise(images01.cpu(), b["sky"].cpu(), cfg.augment.appearance, looks,
                                     self.colour_reference).to(self.device)
            images01, E, true_poses = augment_poses(images01, b["extrinsics"], cfg.augment, rng, step)
            K, depth = b["K"], b["depth"]
            E_true = b["extrinsics"]
            E, depth, scaled = scale_worlds(E, depth, true_poses, cfg.augment, rng)
            # a scaled sample kept its true poses: its true poses are the scaled ones
            E_true = torch.where(scaled.to(E.device).view(-1, 1, 1, 1), E, E_true)
            if cfg.augment.flip_prob > 0:
                flip = torch.from_numpy(rng.random(images01.shape[0]) < cfg.augment.flip_prob)
                if cfg.pose_loss_weight > 0:
                    E_true = mirror(images01, depth, K, E_true, flip.to(self.device))[3]
                images01, depth, K, E = mirror(images01, depth, K, E, flip.to(self.device))
            clean01 = images01  # the photometric term rebuilds the images before colour changes
            images01 = photometric(images01.cpu(), gen, cfg.augment.photometric)
            images01 = greyscale(images01, gen, cfg.augment.grey_prob).to(self.device)
            autocast = inference_precision(self.device, cfg.precision)
            with autocast:
                result = net(normalise(images01, self.model_cfg), K, E)
            multi_samples = true_poses.to(self.device) if cfg.augment.multi_loss == "true_poses" else None
            if fusion_stage:
                with autocast:
                    loss = afnet_loss(result, depth, 1.0, model_depth_range)
                self._fusion_step(loss.depth_fuse)
                value = float(loss.depth_fuse.detach())
            else:
                if stand_in:  # stage 1: sqrt(d_s d_m) stands in for the fusion left out
                    result.d_fuse = torch.sqrt(result.d_single.clamp(min=1e-3) * result.d_multi.clamp(min=1e-3))
                image_samples = (~scaled).to(self.device) if bool(scaled.any()) else None
                with autocast:
                    loss = afnet_loss(result, depth, fused_weight, model_depth_range, multi_samples,
                                      cfg.volume_loss_weight, self.model.cost_volume.depths,
                                      image_samples)
                    if cfg.pose_loss_weight > 0 and result.pose is not None:
                        loss.pose = pose_loss(result.pose, true_relative_poses(E, E_true))
                        loss.total = loss.total + cfg.pose_loss_weight * loss.pose
                    if cfg.photometric_weight > 0:
                        selfsup = b["self_supervised"] & true_poses.to(self.device)
                        loss.photometric = sum(photometric_loss(clean01, E, K, d, selfsup)
                                               for d in (result.d_single, result.d_multi, result.d_fuse))
                        loss.total = loss.total + cfg.photometric_weight * loss.photometric
                self.optimizer.zero_grad(set_to_none=True)
                self.scaler.scale(loss.total).backward()
                self.scaler.unscale_(self.optimizer)
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), o.grad_clip)
                self.scaler.step(self.optimizer)
                self.scaler.update()
                if o.schedule == "steps":
                    self.scheduler.step()
                value = float(loss.total.detach())
            if fusion_stage and step == o.steps:
                running = None  # the fusion stage reports its own (fused L1) loss
            running = value if running is None else 0.95 * running + 0.05 * value
            self.step_times.append(time.time() - t0)
            self.stage_of_step.append(2 if fusion_stage else 1)
            sched = self.fusion_scheduler if fusion_stage else self.scheduler
            bar.set_postfix(stage=2 if fusion_stage else 1, loss=f"{running:.3f}",
                            lr=f"{sched.get_last_lr()[0]:.2e}")
            done = step + 1
            if done % cfg.val_every == 0 or done in (o.steps, total):
                val_result = self._validate(val) if self.dist.main else {}
                if self.dist.main:
                    self._log_validation(done, running, loss.as_floats(), val_result)
            if done % cfg.checkpoint_every == 0 or done in (o.steps, total):
                self._checkpoint(done)
                saved = done
        if self.stopped == "schedule" and done > start and self.dist.main:  # the minutes schedule's end
            val_result = self._validate(val)
            self._log_validation(done, running, loss.as_floats(), val_result)
        if done != saved:  # stopped early: keep what was done
            self._checkpoint(done)
        bar.close()
        if self.stopped and self.progress and self.dist.main:
            print(budget.message(self.stopped, done, self.out_dir), flush=True)
        return val_result

    def _enter_fusion_stage(self) -> torch.nn.Module:
        """Second stage: branches frozen in eval mode, only the fusion trains.
        Returns the module to call (the bare model: the fusion's gradients are
        averaged over processes by `_fusion_step`, not by DDP)."""
        if self.model.skip_fusion:
            self.model.skip_fusion = False
            fusion = {id(p) for p in self.model.fusion.parameters()}
            for p in self.model.parameters():
                p.requires_grad_(id(p) in fusion)
        self.model.eval()
        self.model.fusion.train()
        return self.model

    def _fusion_step(self, loss: torch.Tensor) -> None:
        params = list(self.model.fusion.parameters())
        self.fusion_optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.unscale_(self.fusion_optimizer)
        if self.dist.world > 1:
            for p in params:
                torch.distributed.all_reduce(p.grad)
                p.grad /= self.dist.world
        torch.nn.utils.clip_grad_norm_(params, self.cfg.optim.grad_clip)
        self.scaler.step(self.fusion_optimizer)
        self.scaler.update()
        self.fusion_scheduler.step()

    def _validate(self, val: list[LoadedSequence]) -> dict:
        """AbsRel per branch on the synthetic validation sequences and, as real_<branch>,
        on the held-back real frames (validation.validate)."""
        return validate(self.model, self.model_cfg, val, getattr(self, "real_val", []), self.device)

    def _log_validation(self, step: int, running: float, terms: dict, val: dict) -> None:
        row = {"step": step, "loss": running, **{f"loss_{k}": v for k, v in terms.items()}}
        for name, m in val.items():
            row[f"abs_rel_{name}"] = m["abs_rel"]
            row[f"a1_{name}"] = m["a1"]
        self.history.append(row)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        keys = list(dict.fromkeys(k for r in self.history for k in r))
        with atomic_path(self.out_dir / "metrics.csv") as tmp:
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=keys)
                w.writeheader()
                w.writerows(self.history)
        self._plot()
        if self.progress:
            parts = ", ".join(f"{k} {row[f'abs_rel_{k}']:.4f}" for k in val)
            print(f"[step {step}] loss {running:.4f}; val AbsRel {parts}", flush=True)

    def _plot(self) -> None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        steps = [r["step"] for r in self.history]
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
        axes[0].plot(steps, [r["loss"] for r in self.history])
        axes[0].set(xlabel="step", ylabel="training loss (running)", yscale="log")
        for name in BRANCHES:
            key = f"abs_rel_{name}"
            if any(key in r for r in self.history):
                axes[1].plot(steps, [r.get(key, math.nan) for r in self.history], label=name)
        axes[1].set(xlabel="step", ylabel="validation AbsRel")
        axes[1].legend()
        fig.tight_layout()
        with atomic_path(self.out_dir / "curves.png") as tmp:
            fig.savefig(tmp, dpi=80)
        plt.close(fig)

    def _checkpoint(self, step: int) -> None:
        if not self.dist.main:
            return
        state = {
            "step": step,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict() if self.scheduler is not None else None,
            **({"fusion_optimizer": self.fusion_optimizer.state_dict(),
                "fusion_scheduler": self.fusion_scheduler.state_dict()} if self.fusion_optimizer else {}),
            "model_config": self.model_cfg.model_dump(mode="json"),
            "train_config": json.loads(json.dumps(self.cfg.model_dump(mode="json"))),
            "code_version": self.code_version,
            "history": self.history,
            # Training seconds up to this step, over every process of the run (resumes included).
            "wall_time_s": (None if self.wall_before is None
                            else self.wall_before + time.time() - self._run_t0),
        }
        save_training_checkpoint(self.out_dir / "last.pt", state)

    def _checksums(self, tensors) -> list[str]:
        """A hash of this process's `tensors`, gathered from every process."""
        h = hashlib.sha256()
        for v in tensors:
            h.update(v.detach().cpu().contiguous().numpy().tobytes())
        mine = h.hexdigest()[:16]
        if self.dist.world == 1:
            return [mine]
        out = [None] * self.dist.world
        torch.distributed.all_gather_object(out, mine)
        return out

    def _sync_buffers(self) -> None:
        """BatchNorm statistics from rank 0 to all, as DDP does before each forward:
        the last step's local updates would otherwise differ between processes."""
        if self.dist.world > 1:
            for buf in self.model.buffers():
                torch.distributed.broadcast(buf, src=0)

    def _finish(self, val: dict, wall: float, start: int) -> dict:
        steps_run = len(self.step_times)
        params = self._checksums(self.model.parameters())
        self._sync_buffers()
        checksums = self._checksums(self.model.state_dict().values())
        o = self.cfg.optim
        times = np.asarray(self.step_times)
        stages = np.asarray(self.stage_of_step)
        summary = {
            "steps": o.total_steps,
            "stage_steps": {"joint" if not o.fusion_steps else "branches": o.steps,
                            **({"fusion": o.fusion_steps} if o.fusion_steps else {})},
            "resumed_from_step": start,
            "init_from": self.init_info,
            "steps_this_run": steps_run,
            # Over every process of the run: a resumed run adds the seconds its checkpoint
            # recorded (None where that checkpoint predates the record).
            "wall_time_s": None if self.wall_before is None else self.wall_before + wall,
            "wall_time_this_process_s": wall,
            "total_training_s": None,
            "seconds_per_step": float(np.mean(self.step_times)) if self.step_times else None,
            "seconds_per_step_by_stage": {str(k): float(times[stages == k].mean())
                                          for k in (1, 2) if (stages == k).any()},
            "processes": self.dist.world,
            "weight_checksums": checksums,
            "parameter_checksums": params,
            "weights_identical_across_processes": len(set(checksums)) == 1,
            "code_version": self.code_version,
            "validation": val,
        }
        summary["total_training_s"] = total_training_s(summary)
        finished = start + steps_run >= o.total_steps or self.stopped == "schedule"
        summary["finished"] = finished
        summary["stopped"] = {None: None, "schedule": "the minutes schedule reached its end",
                              "max_minutes": f"max_minutes {o.max_minutes} spent: rerun to resume"
                              }[self.stopped]
        if o.schedule == "minutes":
            summary["steps"] = start + steps_run
        if self.dist.main and finished:
            with atomic_path(self.out_dir / "model.pt") as tmp:
                save_checkpoint(self.model, tmp, extra={"train_summary": summary})
        if self.dist.main:
            write_json(self.out_dir / "summary.json", summary)
        if self.dist.world > 1:
            torch.distributed.barrier()
        return summary
