# Two-stage training with the guided fusion (afnet.fusion.GuidedFusion):
#   .venv/bin/afmap train --config configs/train_cpu_two_stage.yaml
# Stage 1, 4400 steps: the branches with the paper's loss less its fused term
# (the fusion is left out). Stage 2, 1000 steps: only the fusion module trains,
# on the frozen final branches (the fusion design probe, checkpoints/README.md, measured why: a
# fusion fitted to the final branches picks better than one trained alongside
# them). Steps cut from 5000 to 4400 so that both stages fit in 90 min.
# Data, seeds, augmentation and source frames as configs/train_cpu.yaml.
# Result (not shipped; checkpoints/README.md): 91.8 min; validation fused 0.0928
# (multi 0.0962, single 0.0989); held out fused 0.0772 (single 0.0819).
model: cpu
# Sources at least 0.7 m from the reference (configs/sources.py), as the shipped model's.
sources:
  min_baseline: 0.7
model_overrides:
  fusion: guided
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
  steps: 4400
  pct_start: 0.1
  grad_clip: 5.0
  fusion_steps: 1000
  fusion_max_lr: 2.0e-3
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.1
  photometric: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 300
checkpoint_every: 100
out_dir: runs/train_cpu_two_stage
device: auto
