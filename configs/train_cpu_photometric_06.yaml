# Issue 17/20, session 11, an experiment (NOT shipped): stage 5 of the shipped recipe with the
# self-supervised photometric term (afnet.photometric, photometric_weight) on the grey KITTI
# odometry excerpt 06 (camera 0, ground-truth poses, no depth ground truth read), beside stage
# 3's data with the grey augmentation (0.3) and BatchNorm statistics frozen, 130 steps from
# 44af4605 (119.2 min with stages 1-4). Result (checkpoints/README.md, "Grey fine-tunes"):
# orb-mono's depth scale on 06 +35.8 % -> +10.2 % (06 trained on, so in-sample), on 00 (never
# trained on) +31.7 % -> +18.4 %; held-out synthetic fused 0.0785 -> 0.0809, the real raw
# frames 40-55 0.138 -> 0.146 (grey 0.191 -> 0.192).
#   .venv/bin/afmap train --config configs/train_cpu_photometric_06.yaml
model: cpu
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: guided
  exchange: into_multi
init_from: runs/train_cpu_oneway_long_guided/model.pt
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
    - path: ../shared/data/kitti_odometry/sequences/06
      train_frames: [0, 51]
      poses: gt
      camera: 0
      repeat: 80
      supervision: photometric
  camera: 2
optim:
  max_lr: 1.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 130
  pct_start: 0.1
  grad_clip: 5.0
  freeze_norm_statistics: true
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.15
  photometric: 1.5
  grey_prob: 0.3
  flip_prob: 0.5
  multi_loss: true_poses
photometric_weight: 10.0
volume_loss_weight: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 100000
checkpoint_every: 100
out_dir: runs/train_cpu_photometric_06
device: auto
