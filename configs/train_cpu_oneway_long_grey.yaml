# Issue 17/20, session 11: stage 5 of configs/train_cpu_oneway_long.yaml's recipe, in the
# last minutes of the 120-minute budget (stages 1-4: 114.2 min). The shipped 44af4605 reads
# grey images badly: on the held-back real frames 40-55 converted to grey its fused AbsRel is
# 0.191 against 0.138 in colour (single-view 0.214 against 0.141, scale ratio 0.86), and the
# ORB sources and KITTI odometry's cameras 0/1 are grey. So: every branch and the guided
# fusion fine-tuned jointly with the grey augmentation (augment.grey_prob: half the samples,
# every view, turned grey), at 3/8 of stage 3's learning rate, 130 steps (this machine: 2.2 s a step), on stage 3's data
# (synthetic worlds + real frames 0-39; frames 40-55 held back and only scored).
#   5. .venv/bin/afmap train --config configs/train_cpu_oneway_long_grey.yaml
# Run in session 11 (119.0 min with stages 1-4), NOT shipped: grey real frames 0.191 -> 0.167,
# but held-out synthetic fused 0.0785 -> 0.0804, as every fine-tune of the converged
# checkpoint (checkpoints/README.md, "Grey fine-tunes of 44af4605").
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
  camera: 2
optim:
  max_lr: 1.5e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 130
  pct_start: 0.1
  grad_clip: 5.0
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.15
  photometric: 1.5
  grey_prob: 0.5
  flip_prob: 0.5
  multi_loss: true_poses
volume_loss_weight: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 100000
checkpoint_every: 100
out_dir: runs/train_cpu_oneway_long_grey
device: auto
