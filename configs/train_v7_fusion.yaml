# Recipe v7, a fusion-only pass after stage 3 (issue 37's last minutes of 360: a first start of 0.6 min, stopped to take more steps, and this one): from
# checkpoints/stages/v7_final.pt, the branches frozen, only the AF module trains (optim.steps 0,
# fusion_steps), on stage 3's data with its scaled worlds and pose noise, so that the fusion
# learns when the multi-view branch, which now follows the poses, is to be trusted over the
# single-view one (stage 3's AF module leaned on single-view on KITTI 06, where multi-view was
# the better branch: 0.156 against 0.228).
#   .venv/bin/afmap train --config configs/train_v7_fusion.yaml
model: cpu
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: af
  exchange: into_multi
  pose_correction: false
init_from: checkpoints/stages/v7_final.pt
data:
  synthetic:
    train_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011,
                  1012, 1013, 1014, 1015, 1016, 1017, 1018, 1019, 1020, 1021, 1022, 1023,
                  1024, 1025, 1026, 1027, 1028, 1029, 1030, 1031]
    val_seeds: [9000, 9001]
    frames: 100
    cache_dir: cache/synth
    extra_worlds:
      - {parked_cars: 0.0, trees: 0.0, max_speed: 32.0, cruise_min: 0.9,
         curve_radius_m: [500.0, 1000.0], building_setback_m: 30.0, furniture: false, stop: false}
    extra_world_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010]
  real:
    - path: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync
      train_frames: [0, 40]
      val_frames: [40, 56]
      poses: kiss-icp
      camera: 2
      repeat: 10
  camera: 2
optim:
  max_lr: 2.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 0
  fusion_steps: 1500
  fusion_max_lr: 1.0e-3
  pct_start: 0.1
  grad_clip: 5.0
  max_minutes: 9.0
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.1
  identity_prob: 0.1
  photometric: 1.5
  grey_prob: 0.15
  flip_prob: 0.5
  multi_loss: true_poses
  world_scale_prob: 0.6
  world_scale_max: 0.25
  appearance:
    prob: 0.7
    colour_reference:
      - path: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync
        camera: 2
        frames: [0, 40]
volume_loss_weight: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 100000
checkpoint_every: 100
out_dir: runs/v7_fusion
device: auto
