# Stage 1 of the shipped recipe (configs/train_cpu_oneway_long.yaml lists all four; issue 17):
# the matching stage (stage: matching, pipeline/training/matching_stage.py). Only what builds
# the cost volume trains -- the backbone, the matching features and the cost volume's 3D
# reduction of an afnet_cpu model -- with a loss on the cost volume itself, no decoder:
# soft-argmax log-depth L1 + 0.1 x the nearest-plane cross-entropy, 1200 steps of batch 4 at
# 320x96 with an exposure change of +-20 %; at its end the volume's depth is scored on the
# held-out worlds 4000/4001 at true poses, pose noise 0.05 and ID (eval.json). Its model.pt
# is the init_from of stage 2 (configs/train_cpu_matching_joint_oneway.yaml).
#   .venv/bin/afmap train --config configs/train_matching.yaml                 # 1200 steps: ~15 min
#   .venv/bin/afmap train --config configs/train_matching.yaml --out runs/v7_matching
# scripts/matching_stage.py, which trained it before, now runs this config; its flags are
# these keys (--set KEY=VALUE):
#   --depth-planes inverse    model_overrides.depth_planes=inverse
#   --matching-scale 2        model_overrides.matching_scale=2    (the volume at 1/2: 160x48)
#   --visibility masked       model_overrides.visibility=masked
#   --data-size 640x192 --crop 320x96 --eval-size 640x192
#                             matching.data_size=[640,192] matching.crop=[320,96]
#                             matching.eval_size=[640,192]
#   --seeds 1000-1002         data.synthetic.train_seeds=[1000,1001,1002]  (each seed written out)
#   --steps N                 optim.steps=N val_every=N
stage: matching
model: cpu
# Sources at least 0.7 m from the reference (configs/sources.py), as the shipped model's.
sources:
  min_baseline: 0.7
model_overrides:
  max_depth: 80.0
  depth_planes: log
  matching_scale: 4
  visibility: release
matching:
  ce_weight: 0.1
  exposure: 0.2
  data_size: null
  crop: null
  eval_seeds: [4000, 4001]
  eval_frames: 40
  eval_every: 2
  eval_size: null
data:
  synthetic:
    train_seeds: [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011,
                  1012, 1013, 1014, 1015, 1016, 1017, 1018, 1019, 1020, 1021, 1022, 1023]
    val_seeds: []
    frames: 100
    cache_dir: cache/synth
  camera: 2
optim:
  max_lr: 1.0e-3
  weight_decay: 1.0e-2
  batch_size: 4
  steps: 1200
  pct_start: 0.1
  grad_clip: 5.0
seed: 0
threads: 2
# The volume is scored once, at the end (it takes about as long as 20 steps).
val_every: 1200
checkpoint_every: 50
# As the script: weights in torch's default memory format (the same numbers, step by step).
channels_last: false
out_dir: runs/matching_stage
device: auto
