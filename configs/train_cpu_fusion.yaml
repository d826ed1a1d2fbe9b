# Second run of the shipped recipe: the guided fusion fitted to the frozen branches
# of the joint run (configs/train_cpu.yaml, 5000 steps, 86.5 min):
#   .venv/bin/afmap train --config configs/train_cpu.yaml
#   .venv/bin/afmap train --config configs/train_cpu_fusion.yaml
# optim.steps 0: no branch step; 300 steps of the fusion module alone
# (afnet.fusion.GuidedFusion, from scratch; the joint run's AF module is dropped)
# on the same augmented training batches, the branches in eval mode.
# Why: the fusion design probe (checkpoints/README.md, "Guided fusion and two-stage
# training") found a fusion fitted to the final branches
# better than one trained alongside them, and the guided inputs better again;
# two-stage runs that trained the branches without the AF module
# (configs/train_cpu_two_stage.yaml, configs/train_cpu_guided.yaml) got weaker
# branches (checkpoints/README.md).
model: cpu
# Sources at least 0.7 m from the reference (configs/sources.py), as the shipped model's.
sources:
  min_baseline: 0.7
model_overrides:
  fusion: guided
init_from: runs/train_cpu_baseline/model.pt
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
  steps: 0
  pct_start: 0.1
  grad_clip: 5.0
  fusion_steps: 300
  fusion_max_lr: 2.0e-3
augment:
  pose_noise_prob: 0.3
  pose_noise_max_delta: 0.05
  identity_prob: 0.1
  photometric: 1.0
loss_in_model_depth_range: true
seed: 0
threads: 2
val_every: 100
checkpoint_every: 100
out_dir: runs/train_cpu_fusion
device: auto
