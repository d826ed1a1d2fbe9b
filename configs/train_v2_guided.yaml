# Recipe v2 (issue 17/20, session 13, 2026-12-17): the shipped one-way recipe of
# configs/train_cpu_oneway_long.yaml with two changes:
# - the cost volume's planes uniform in inverse depth (model depth_planes: inverse), if the
#   matching stage's own depth says so (benchmarks/RESULTS_probe.md, section 8: the same
#   as log planes at true poses; taken since that stage was already run);
# - the grey augmentation (augment.grey_prob 0.3: per sample, every view grey, as KITTI
#   odometry's cameras 0/1 and the ORB sources give them) from stage 2 on, not as a
#   fine-tune (checkpoints/README.md, "Grey fine-tunes of 44af4605": every fine-tune of the
#   converged checkpoint cost the synthetic worlds 2-4.5 %).
# Stages, each from the one before (init_from), 120 minutes in all at most:
#   1. .venv/bin/python scripts/matching_stage.py --steps 1200 --depth-planes inverse --out runs/matching_stage_inverse
#   2. .venv/bin/afmap train --config configs/train_v2_joint.yaml
#   3. .venv/bin/afmap train --config configs/train_v2_long.yaml
#   4. .venv/bin/afmap train --config configs/train_v2_guided.yaml
# Run in session 13 (94.7 min in all), NOT shipped: held-out fused 0.0821 and the held-back
# real frames 0.183 against the shipped 0.0785 / 0.138, though better on KITTI 06 and 00
# (checkpoints/README.md, "Recipe v2").
# This is stage 4: configs/train_cpu_oneway_long_guided.yaml (the guided fusion on the
# frozen branches) plus the two changes.
model: cpu
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: guided
  exchange: into_multi
  depth_planes: inverse
init_from: runs/v2_long/model.pt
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
  steps: 0
  fusion_steps: 300
  fusion_max_lr: 2.0e-3
  pct_start: 0.1
  grad_clip: 5.0
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.15
  photometric: 1.5
  flip_prob: 0.5
  grey_prob: 0.3
  multi_loss: true_poses
volume_loss_weight: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 150
checkpoint_every: 100
out_dir: runs/v2_guided
device: auto
