# The run of the checkpoint shipped before the present one (held-out fused AbsRel
# 0.0828): adjacent source frames, fp32 default memory format, 4000 steps in 80.9 min.
#   .venv/bin/afmap train --config configs/train_cpu_adjacent.yaml
# 24 synthetic training worlds (seeds 1000-1023, both colour cameras), two held-out
# validation worlds (9000, 9001); seeds from 4000 up are never used in training
# and serve the evaluations (the demo uses 4242).
model: cpu
# Adjacent source frames (the paper's windows): this run was made before sources.min_baseline.
sources:
  min_baseline: 0.0
channels_last: false
data:
  synthetic:
    train_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011,
                  1012, 1013, 1014, 1015, 1016, 1017, 1018, 1019, 1020, 1021, 1022, 1023]
    val_seeds: [9000, 9001]
    frames: 100
    cache_dir: cache/synth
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
  photometric: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 300
checkpoint_every: 100
out_dir: runs/train_cpu
device: auto
