# Recipe v7, stage 2 (run in session 21, 2026-12-25: 7148 steps in 125.1 min, AMD EPYC 2 cores;
# checkpoints/stages/v7_real.pt, its weights stored as float16): from the synthetic-only stage 1
# (checkpoints/stages/v7_synthetic.pt, committed), the synthetic worlds with their new looks
# beside the raw drive's frames 0-39 at far fewer repeats than the shipped chain's 40 (issue 37:
# the shipped checkpoint fits the one drive), and AFNet-Pose's pose decoder trained from
# scratch on the pose-noise samples (pose_correction, pose_loss_weight). Frames 40-55 stay held
# back and only scored. On a minutes schedule inside one session's 150 minutes (125 here, to
# leave the session time to score it):
#   .venv/bin/afmap train --config configs/train_v7_real.yaml
model: cpu
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: af
  exchange: into_multi
  pose_correction: true
init_from: checkpoints/stages/v7_synthetic.pt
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
  max_lr: 4.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 12000
  pct_start: 0.1
  grad_clip: 5.0
  max_minutes: 125
  schedule: minutes
augment:
  pose_noise_prob: 0.4
  pose_noise_max_delta: 0.1
  identity_prob: 0.15
  photometric: 1.5
  grey_prob: 0.15
  flip_prob: 0.5
  multi_loss: true_poses
  appearance:
    prob: 0.7
    colour_reference:
      - path: ../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync
        camera: 2
        frames: [0, 40]
volume_loss_weight: 1.0
pose_loss_weight: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 800
checkpoint_every: 100
out_dir: runs/v7_real
device: auto
