# (Since 2026-12-16 evening the shipped checkpoint is the one-way recipe of
# configs/train_cpu_oneway_long.yaml; this run is the second of the recipe before it, a13b6d80.)
# Third run of the shipped recipe (issue 17): real images and a depth range to 80 m.
#   .venv/bin/afmap train --config configs/train_cpu.yaml        # 5000 joint steps, synthetic, 1..60 m (86.5 min)
#   .venv/bin/afmap train --config configs/train_cpu_real.yaml   # this run
# It starts from the first run's model (its branches and its jointly trained AF module,
# the paper's fusion) and fine-tunes everything jointly on the synthetic worlds plus the
# first 40 frames of the real KITTI raw excerpt (LiDAR ground truth, kiss-icp poses).
# Frames 40-55 of that drive are held back: scored during training (real_* columns of
# metrics.csv, to choose), never trained on.
# What changes against the first run, and why:
# - max_depth 80: KITTI scores to 80 m; the anchors and cost-volume planes are
#   recomputed for 1..80 m (no weight changes shape) and the loss keeps ground truth
#   to 80 m.
# - augment.multi_loss true_poses: the multi-view L1 term sees only samples with true
#   poses, so the branch is not taught to give the right depth from perturbed poses
#   (which it can only learn by ignoring them); the fused and confidence terms still see
#   every sample, so the fusion learns when to distrust it.
# - augment.flip_prob 0.5: left-right mirroring (images, depth, cx, poses alike), which
#   doubles what 40 real frames can teach.
model: cpu
# Sources at least 0.7 m from the reference (configs/sources.py), as the shipped model's.
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: af
init_from: runs/train_cpu_baseline/model.pt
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
  max_lr: 3.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 1300
  pct_start: 0.1
  grad_clip: 5.0
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.1
  photometric: 1.5
  flip_prob: 0.5
  multi_loss: true_poses
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 650
checkpoint_every: 100
out_dir: runs/train_cpu_real
device: auto
