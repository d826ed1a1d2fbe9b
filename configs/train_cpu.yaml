# (Since 2026-12-16 evening the shipped checkpoint is the one-way recipe of
# configs/train_cpu_oneway_long.yaml; this run is the first of the recipe before it, a13b6d80.)
# The first of the two training runs of the shipped checkpoint
# (checkpoints/afnet_cpu.pt; the second is configs/train_cpu_fusion.yaml, which
# fits the guided fusion to this run's frozen branches). On its own, with its AF
# module, it was the checkpoint shipped before (sha256 adc56192...): sources at
# least 0.7 m away (sources.min_baseline below) and channels_last
# convolutions, 5000 steps in 86.5 min. (It ran as configs/train_cpu_baseline.yaml,
# the same content, at code a54542d.)
#   .venv/bin/afmap train --config configs/train_cpu.yaml
# 24 synthetic training worlds (seeds 1000-1023, both colour cameras), two held-out
# validation worlds (9000, 9001); seeds from 4000 up are never used in training
# and serve the evaluations (the demo uses 4242).
model: cpu
# Sources at least 0.7 m from the reference (configs/sources.py), as the shipped model's.
sources:
  min_baseline: 0.7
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
  steps: 5000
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
out_dir: runs/train_cpu_baseline
device: auto
