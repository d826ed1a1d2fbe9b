# Recipe v6 (issue 20, session 19, 2026-12-17): recipe v5 with the highway world on a third of
# the training seeds (1000-1007: 16 of 64 training sequences instead of 48 of 96), so that the
# streets get back most of the steps v5 gave the highways; the real drive's frames repeated 53
# times (40 in v5) to keep their share of the samples the shipped chain's (a quarter). Stage 3 was
# to be 800 steps longer (5000); this session's machine ran stage 2 at 1.21 s/step (v5's: 0.91), so
# it is 3400 to stay inside the budget. Stage 1 is v5's (the shipped stage 1, 15.7 min, counted).
# Stages, each from the one before (init_from), 120 minutes in all at most:
#   1. .venv/bin/python scripts/matching_stage.py --steps 1200 --out runs/matching_stage_v5   # the shipped stage 1
#   2. .venv/bin/afmap train --config configs/train_v6_joint.yaml
#   3. .venv/bin/afmap train --config configs/train_v6_long.yaml
#   4. .venv/bin/afmap train --config configs/train_v6_guided.yaml
# This is stage 4.
model: cpu
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: guided
  exchange: into_multi
init_from: runs/v6_long/model.pt
data:
  synthetic:
    train_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011,
                  1012, 1013, 1014, 1015, 1016, 1017, 1018, 1019, 1020, 1021, 1022, 1023]
    val_seeds: [9000, 9001]
    frames: 100
    cache_dir: cache/synth
    extra_worlds:
      - {parked_cars: 0.0, trees: 0.0, max_speed: 32.0, cruise_min: 0.9,
         curve_radius_m: [500.0, 1000.0], building_setback_m: 30.0, furniture: false, stop: false}
    extra_world_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007]
  real:
    - path: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync
      train_frames: [0, 40]
      val_frames: [40, 56]
      poses: kiss-icp
      pose_options: {ground: split}
      camera: 2
      repeat: 53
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
  multi_loss: true_poses
volume_loss_weight: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 150
checkpoint_every: 100
out_dir: runs/v6_guided
device: auto
