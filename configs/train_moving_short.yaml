# Diagnostic run (12 min): does the multi-view branch use the poses when the ego keeps
# moving? No stop in the drive, no pose noise, 600 steps. Checked with scripts/pose_sensitivity.py
# (removed in issue 39); its figures: checkpoints/README.md, "Diagnostic: moving data makes the
# multi-view branch use the poses".
model: cpu
# Adjacent source frames (the paper's windows): this run was made before sources.min_baseline.
sources:
  min_baseline: 0.0
data:
  synthetic:
    train_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011]
    val_seeds: [9000]
    frames: 100
    cache_dir: cache/synth
    world: {stop: false}
  camera: 2
optim:
  max_lr: 6.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 600
  pct_start: 0.1
  grad_clip: 5.0
augment:
  pose_noise_prob: 0.0
  pose_noise_max_delta: 0.05
  identity_prob: 0.0
  photometric: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 300
checkpoint_every: 100
out_dir: runs/train_moving_short
device: auto
