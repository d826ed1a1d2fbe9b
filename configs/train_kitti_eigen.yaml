# The released AFNet KITTI recipe on the Eigen split (issue 40): the released architecture
# (configs/afnet_official.yaml: ConvNeXt-T, 352x1216, 96 log-spaced planes and 512 anchors
# over 1..60 m, 3-frame windows) with the paper's AF module, trained on KITTI's annotated
# depth of kitti_eigen_train.txt (22,285 frames) with the drives' OXTS poses.
#
#   .venv/bin/afmap train --config configs/train_kitti_eigen.yaml \
#       --set data.split.data_root=$KITTI        # rawdata/<date>/... beside train/, val/
#
# The hyper-parameters are those the released code runs (Junda24/AFNet: configs/kitti.conf,
# configs/base.conf, trainer_base_kitti.py fetch_optimizer): LR 1e-4, 50 epochs, batch 3,
# AdamW (weight decay 1e-5), OneCycleLR with pct_start 0.01, linear annealing and no
# momentum cycling, gradients clipped at norm 10. kitti.conf also lists DECAY_STEP_LIST
# [10, 20] (step decay at epochs 10 and 20), but its scheduler (build_scheduler) is
# commented out in the released trainer: the one-cycle rate is what ran, so it is the one
# here. The paper says one-cycle, 40 epochs.
#
# Steps: 50 epochs x ceil(22,285 / 3) = 371,450 steps of one process at batch 3. The
# release trained on 3 GPUs with batch 3 each (a global batch of 9); under torchrun with 3
# processes (batch_size is per process) 50 epochs are 123,817 steps: --set optim.steps=123817.
#
# Where this differs from the release, on purpose or for want of an option:
# - fusion af: the paper's AF module, trained jointly (the release has none and trains the
#   two depth branches' L1 only): use model_overrides.fusion none for the release's own
#   training; with af the loss adds the fused L1 and the confidence terms (afnet/loss.py).
# - augment: pose noise and ID samples, as the AF module is trained in the paper (the
#   release: perturb_pose 0); photometric 0.5 (brightness, contrast, gamma, colour about
#   +-10 %) where the release takes gamma, brightness and colour in 0.9..1.1 half the time.
# - windows: the adjacent frames (sources.min_baseline 0); the release takes t-2 and t+2.
# - the image is resized to 1216x352 (as everywhere here); the release crops the bottom
#   centre 1216x352 of it.
# Not run: no KITTI download and no GPU here (tests/test_train_split.py runs a few steps
# of a tiny network from a split fixture on the CPU).
model: official
model_overrides:
  fusion: af
sources:
  min_baseline: 0.0
data:
  synthetic: null
  split:
    file: ../shared/reference/afnet_splits/kitti_eigen_train.txt
    val_file: ../shared/reference/afnet_splits/kitti_eigen_val.txt
    data_root: data/kitti
    gt: annotated
    poses: gt
optim:
  max_lr: 1.0e-4
  weight_decay: 1.0e-5
  batch_size: 3
  steps: 371450
  pct_start: 0.01
  anneal_strategy: linear
  cycle_momentum: false
  grad_clip: 10.0
augment:
  pose_noise_prob: 0.5
  pose_noise_max_delta: 0.05
  identity_prob: 0.1
  photometric: 0.5
loss_in_model_depth_range: true
val_every: 7429  # an epoch
checkpoint_every: 1000
out_dir: runs/train_kitti_eigen
device: auto
seed: 0
