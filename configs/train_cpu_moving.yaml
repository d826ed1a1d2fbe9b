# Experiment (2026-12-13, 73.5 min; not shipped, see checkpoints/README.md):
#   .venv/bin/afmap train --config configs/train_cpu_moving.yaml
# 24 synthetic training worlds (seeds 1000-1023, both colour cameras), two held-out
# validation worlds (9000, 9001); seeds from 4000 up are never used in training
# and serve the evaluations. Only the drive without the stop; true poses only for the
# first 1000 steps, then pose noise and ID samples.
model: cpu
# Adjacent source frames (the paper's windows): this run was made before sources.min_baseline.
sources:
  min_baseline: 0.0
data:
  synthetic:
    train_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011,
                  1012, 1013, 1014, 1015, 1016, 1017, 1018, 1019, 1020, 1021, 1022, 1023]
    val_seeds: [9000, 9001]
    frames: 100
    cache_dir: cache/synth
    world: {stop: false}
  camera: 2
optim:
  max_lr: 6.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 4000
  pct_start: 0.1
  grad_clip: 5.0
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.1
  pose_noise_from_step: 1000
  photometric: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 300
checkpoint_every: 100
out_dir: runs/train_cpu_moving
device: auto
