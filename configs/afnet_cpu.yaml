# The CPU-sized AFNet the project ships (checkpoints/afnet_cpu.pt): the small
# preset at 320x96, chosen by measurement (benchmarks/bench_train_step.py):
# 1.0 s per training step of batch 4 on the two cores, against 1.8 s at
# 416x128 and 13 s at 640x192. MobileNetV2 backbone (the paper's light model)
# with narrower heads, 48 depth hypotheses and 128 anchors over 1..60 m. The shipped
# recipe's stages (configs/train_cpu_oneway_long.yaml lists them) set, with
# model_overrides, the range 1..80 m, the one-way exchange and the guided fusion, so
# the shipped checkpoint's stored config says max_depth 80, exchange into_multi and
# fusion guided. Which frames are a
# window's sources is not part of the model: the training configs say it (sources:
# min_baseline 0.7 for the shipped model, chosen on the validation seeds 9000/9001,
# where the synthetic car brakes and stands still) and the checkpoint stores it.
backbone: mobilenet_v2
min_depth: 1.0
max_depth: 60.0
num_depth_bins: 48
num_anchors: 128
num_views: 3
matching_channels: 16
cost_reduce_channels: 8
decoder_channels: [32, 64, 128]
exchange_channels: 64
head_channels: 64
depth_feature_channels: 64
upsample_channels: 16
fusion: af
fusion_channels: 16
photometric_scale: 0.1
height: 96
width: 320
image_mean: [0.485, 0.456, 0.406]
image_std: [0.229, 0.224, 0.225]
