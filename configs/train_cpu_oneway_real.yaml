# Issue 17, the third stage of a candidate recipe with the one-way exchange (the model's
# `exchange: into_multi`: the single-view branch sees no multi-view feature, so it stays
# free of the poses, and the multi-view branch gets both):
#   1. .venv/bin/afmap train --config configs/train_matching.yaml                          # 21.3 min
#   2. .venv/bin/afmap train --config configs/train_cpu_matching_joint_oneway.yaml       # 26.3 min
#   3. .venv/bin/afmap train --config configs/train_cpu_oneway_real.yaml                 # this one
# Stage 3 goes on from stage 2's model over the synthetic worlds and the first 40 frames of
# the real raw drive (frames 40-55 held back, only scored), as train_cpu_real.yaml does for
# the shipped checkpoint; ID samples a little more often (0.15) so that the AF module learns
# to fall back on the single-view depth when the poses say nothing.
model: cpu
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: af
  exchange: into_multi
init_from: runs/matching_joint_oneway/model.pt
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
  steps: 2600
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
val_every: 650
checkpoint_every: 100
out_dir: runs/train_cpu_oneway_real
device: auto
