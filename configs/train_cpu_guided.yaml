# Two-stage training with the guided fusion and the geometric-mean stand-in:
#   .venv/bin/afmap train --config configs/train_cpu_guided.yaml
# Stage 1, 4400 steps: the branches with the paper's full loss, the fused L1
# term taken on sqrt(d_s d_m) (optim.stage1_fused_term: geometric_mean), which
# the jointly trained AF module matches to 1e-3; so the branches get the
# gradients of the joint run (configs/train_cpu.yaml), without the fusion.
# Stage 2, 400 steps: only the guided fusion trains, on the frozen final
# branches. Steps chosen so both stages fit in 90 min at up to 1.13 s/step.
# Data, seeds, augmentation and source frames as configs/train_cpu.yaml.
# Result (not shipped; checkpoints/README.md): stopped at step 4328; branches at
# step 4200 much weaker than the joint run's (validation single 0.0968, multi
# 0.0931 against 0.0896 / 0.0868). The fusion stage was cut from 800 to 400
# steps at a resume from step 1400.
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
  fusion_steps: 400
  fusion_max_lr: 2.0e-3
  stage1_fused_term: geometric_mean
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
out_dir: runs/train_cpu_guided
device: auto
