# Recipe v6, stage 3b (issue 20, session 19): stage 3 of configs/train_v6_long.yaml ran at 0.97
# s/step once under way (stage 2 at 1.21), leaving about 20 of the budget's minutes; this stage
# spends them on a second, lower cycle over the same data (max_lr 2e-4, 950 steps), from stage 3's
# model. Chosen against stage 3 alone on the validation and selection worlds, never the held-out
# ones. Its fusion stage is configs/train_v6_more_guided.yaml.
model: cpu
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: af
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
  max_lr: 2.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 950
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
val_every: 475
checkpoint_every: 100
out_dir: runs/v6_more
device: auto
