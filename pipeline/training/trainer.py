"""`Trainer`: one training run of AFNet, resumable, single- or multi-process.

run() reads as the steps: prepare data (training_data), build model and optimiser (with
weights from another checkpoint: weight_transfer), resume, train with periodic validation
and checkpoints, write the final checkpoint and a summary. Each training step is the
stage's batch and loss (training_step.DepthStep for the depth stages, matching_stage.
MatchingStep for `stage: matching`), then the optimiser step; the history of validations is
history's. Outputs in `out_dir`:

    last.pt            training checkpoint (atomic; resumable)
    model.pt           the model alone (afnet.checkpoint format) at the end
    metrics.csv        one row per validation: step, losses, AbsRel per branch
    curves.png         training and validation curves
    eval.json          stage matching: the volume's depth per setting and depth band
    config.yaml        the effective config
    summary.json       steps, wall time, per-step time, final validation metrics
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from afmap_core.atomic import atomic_path, write_json, write_text
from afmap_core.device import resolve_device
from afmap_core.errors import CheckpointError, ConfigError
from afmap_core.provenance import code_version
from afnet.checkpoint import save_checkpoint
from afnet.model import AFNet, use_channels_last
from afnet.precision import inference_precision
from configs.model import LEGACY_SOURCE_KEY
from configs.train import TrainConfig
from pipeline.evaluation.depth_bands import bands_markdown
from pipeline.training import history
from pipeline.training.budget import Budget, MinutesOneCycle
from pipeline.training.engine import (init_distributed, load_training_checkpoint,
                                      save_training_checkpoint)
from pipeline.training.matching_stage import (MatchingStep, headline, matching_parameters,
                                              write_evaluation)
from pipeline.training.samples import LoadedSequence, WindowDataset
from pipeline.training.training_data import TrainingData, prepare_training_data
from pipeline.training.training_step import DepthStep
from pipeline.training.validation import validate
from pipeline.training.weight_transfer import init_from, total_training_s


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
        if cfg.stage == "matching" and self.dist.world > 1:
            raise ConfigError("stage 'matching' runs in one process (its loss reads the model's "
                              "parts, which DistributedDataParallel does not average): run it "
                              "without torchrun")
        #: The code that trains: taken now, so that edits made while a long run
        #: goes on are not credited to it (a resumed run keeps its first version).
        self.code_version = code_version()
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        #: Validation rows (history.record), kept in the training checkpoint.
        self.history: list[dict] = []
        self.real_val: list[LoadedSequence] = []
        self.colour_reference = None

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
        self.init_info = (init_from(self.model, self.model_cfg, self.cfg.init_from)
                          if self.cfg.init_from else None)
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
        matching = self.cfg.stage == "matching"
        #: The stage's batch and loss of one step.
        self.training_step = (MatchingStep(self.cfg, self.model_cfg, self.device) if matching
                              else DepthStep(self.cfg, self.model_cfg, self.device, self.colour_reference))
        #: What the first optimiser trains (and its gradients' clip covers).
        self.trained = matching_parameters(self.model) if matching else list(self.model.parameters())
        o = self.cfg.optim
        self.optimizer = torch.optim.AdamW(self.trained, lr=o.max_lr, weight_decay=o.weight_decay)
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
        """Steps start..total: each the stage's batch and loss, the optimiser step, then the
        cadence (validation, checkpoint). -> the last validation's figures."""
        from tqdm import tqdm

        cfg, o = self.cfg, self.cfg.optim
        total = o.total_steps
        bar = tqdm(range(start, total), initial=start, total=total, desc="train",
                   disable=not (self.progress and self.dist.main), dynamic_ncols=True)
        running = loss = None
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
            net = self._enter_fusion_stage() if fusion_stage else self._enter_first_stage()
            batch = self.training_step.batch(data, step, self.dist)
            loss = self.training_step.loss(net, self.model, batch, fusion_stage)
            value = self._fusion_step(loss.depth_fuse) if fusion_stage else self._optimiser_step(loss.total)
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

    def _enter_first_stage(self) -> torch.nn.Module:
        """The joint stage (or the branches' stage, or the matching stage): the model in
        training mode (its BatchNorm statistics frozen with optim.freeze_norm_statistics).
        Returns the module to call (DDP's wrapper under torchrun)."""
        self.model.train()
        if self.cfg.optim.freeze_norm_statistics:
            for m in self.model.modules():
                if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                    m.eval()
        return self.ddp or self.model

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

    def _optimiser_step(self, loss: torch.Tensor) -> float:
        """The first optimiser's step on `loss` (gradients clipped over what it trains) ->
        the loss's value."""
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.unscale_(self.optimizer)
        torch.nn.utils.clip_grad_norm_(self.trained, self.cfg.optim.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        if self.cfg.optim.schedule == "steps":
            self.scheduler.step()
        return float(loss.detach())

    def _fusion_step(self, loss: torch.Tensor) -> float:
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
        return float(loss.detach())

    def _validate(self, val: list[LoadedSequence]) -> dict:
        """AbsRel per branch on the synthetic validation sequences and, as real_<branch>,
        on the held-back real frames (validation.validate). Stage matching: the volume's
        depth on its held-out worlds (matching_stage.evaluate_volume, written to eval.json;
        its figures over 1..80 m returned, matching_stage.headline)."""
        if self.cfg.stage == "matching":
            result = self.training_step.validate(self.model)
            write_evaluation(self.out_dir, result)
            if self.progress:
                print(bands_markdown(result), flush=True)
            return headline(result)
        return validate(self.model, self.model_cfg, val, self.real_val)

    def _log_validation(self, step: int, running: float, terms: dict, val: dict) -> None:
        row = history.record(self.history, self.out_dir, step, running, terms, val)
        if self.progress:
            parts = ", ".join(f"{k} {row[f'abs_rel_{k}']:.4f}" for k in val)
            print(f"[step {step}] loss {running:.4f}; val AbsRel {parts}", flush=True)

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

    def _first_stage_name(self) -> str:
        if self.cfg.stage == "matching":
            return "matching"
        return "branches" if self.cfg.optim.fusion_steps else "joint"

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
            "stage_steps": {self._first_stage_name(): o.steps,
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
