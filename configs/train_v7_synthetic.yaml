# Recipe v7, stage 1 of the staged budget (issue 37): the synthetic-only stage. Up to 6 hours in
# all, in stages of at most 150 minutes (one per session), each stage's model committed under
# checkpoints/stages/ so the next one starts from a fresh clone (checkpoints/README.md):
#   1a. .venv/bin/afmap train --config configs/train_matching.yaml --out runs/v7_matching
#   1b. .venv/bin/afmap train --config configs/train_v7_synthetic.yaml     # this one
# Stage 1b is the shipped recipe's stage 2 (configs/train_cpu_matching_joint_oneway.yaml) with
# the appearance randomisation of pipeline/training/appearance.py (colour statistics of the raw
# drive's frames 0-39 -- six numbers a frame, never its depth, poses or pixels as input --,
# exposure, sky, blur, vignetting, sensor noise) and KITTI's grey cameras (grey_prob), 32 street
# seeds and the highway world on 11 of them (recipe v6's share), on a minutes schedule: the
# one-cycle rate follows the wall clock and reaches its end at max_minutes, however fast the
# session's machine is. No real frame is trained on: this is the checkpoint that sequence
# adaptation (issue 38) starts from.
model: cpu
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: af
  exchange: into_multi
init_from: runs/v7_matching/model.pt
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
  camera: 2
optim:
  max_lr: 6.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 8000          # the most it takes; the minutes schedule ends it first
  pct_start: 0.1
  grad_clip: 5.0
  max_minutes: 95
  schedule: minutes
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.1
  photometric: 1.0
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
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 600
checkpoint_every: 100
out_dir: runs/v7_synthetic
device: auto
