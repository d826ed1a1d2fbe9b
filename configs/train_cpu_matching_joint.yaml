# Experiment (issue 17, not a shipped recipe): the joint stage after
# the matching stage (configs/train_matching.yaml). It starts from that stage's model
# (backbone, matching features and cost-volume reduction trained on the cost volume alone,
# 1200 steps)
# with fresh decoders, and keeps the loss on the cost volume (volume_loss_weight)
# beside the paper's loss. Synthetic worlds only: the question is whether the
# multi-view branch then takes its depth from matching (benchmarks/RESULTS_probe.md).
#   .venv/bin/afmap train --config configs/train_matching.yaml
#   .venv/bin/afmap train --config configs/train_cpu_matching_joint.yaml
model: cpu
# Sources at least 0.7 m from the reference (configs/sources.py), as the shipped model's.
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  fusion: af
init_from: runs/matching_stage/model.pt
data:
  synthetic:
    train_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011,
                  1012, 1013, 1014, 1015, 1016, 1017, 1018, 1019, 1020, 1021, 1022, 1023]
    val_seeds: [9000, 9001]
    frames: 100
    cache_dir: cache/synth
  camera: 2
optim:
  max_lr: 6.0e-4
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 1200
  pct_start: 0.1
  grad_clip: 5.0
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.1
  photometric: 1.0
  flip_prob: 0.5
  multi_loss: true_poses
volume_loss_weight: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 600
checkpoint_every: 100
out_dir: runs/matching_joint
device: auto
