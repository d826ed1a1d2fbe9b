# A CPU-sized AFNet: MobileNetV2 backbone (the paper's light variant) with
# narrower heads, fewer hypotheses and anchors, at 192x640 (KITTI's aspect).
# Widths are a starting point; training picks the final ones by measurement
# (benchmarks/bench_afnet.py prints time and GFLOPs per frame).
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
height: 192
width: 640
image_mean: [0.485, 0.456, 0.406]
image_std: [0.229, 0.224, 0.225]
