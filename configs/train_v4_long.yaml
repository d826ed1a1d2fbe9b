# Recipe v4 (issue 17/20, session 14, 2026-12-17): the shipped one-way recipe of
# configs/train_cpu_oneway_long.yaml with one change: the cost volume's planes uniform in
# inverse depth (model depth_planes: inverse). Recipe v2 had it with the grey augmentation;
# recipe v3 (grey alone) says the planes made v2 better on the drives never trained on and
# the grey augmentation did not (checkpoints/README.md, "Recipe v3"). v4 = v2 less the grey.
# Stages, each from the one before (init_from), 120 minutes in all at most:
#   1. .venv/bin/python scripts/matching_stage.py --steps 1200 --depth-planes inverse --out runs/matching_stage_inverse  # v2's (14.9 min)
#   2. .venv/bin/afmap train --config configs/train_v4_joint.yaml
#   3. .venv/bin/afmap train --config configs/train_v4_long.yaml
#   4. .venv/bin/afmap train --config configs/train_v4_guided.yaml
# This is stage 3: configs/train_cpu_oneway_long.yaml with inverse-depth planes (real frames 0-39
# trained on, 40-55 held back and only scored).
model: cpu
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: af
  exchange: into_multi
  depth_planes: inverse
init_from: runs/v4_joint/model.pt
data:
  synthetic:
    train_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011,
                  1012, 1013, 1014, 1015, 1016, 1017, 1018, 1019, 1020, 1021, 1022, 1023]
    val_seeds: [9000, 9001]
    frames: 100
    cache_dir: cache/synth
  real:
    - path: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync
      train_frames: [0, 40]
      val_frames: [40, 56]
      poses: kiss-icp
      pose_options: {ground: keep}  # as run: kiss-icp's default before 'split'
      camera: 2
      repeat: 40
  camera: 2
optim:
  max_lr: 4.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 4200
  pct_start: 0.1
  grad_clip: 5.0
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.15
  photometric: 1.5
  flip_prob: 0.5
  multi_loss: true_poses
volume_loss_weight: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 700
checkpoint_every: 100
out_dir: runs/v4_long
device: auto
