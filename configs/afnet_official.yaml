# The released AFNet KITTI model (authors' configs/kitti.conf): ConvNeXt-T,
# 96 log-spaced hypotheses and 512 anchors over 1..60 m, 352x1216 input.
# The release has no AF module, so with its weights d_fuse comes from the
# parameter-free rule (confidence + photometric consistency).
backbone: convnext_tiny
min_depth: 1.0
max_depth: 60.0
num_depth_bins: 96
num_anchors: 512
num_views: 3
matching_channels: 32
cost_reduce_channels: 8
decoder_channels: [64, 128, 256]
exchange_channels: 128
head_channels: 128
depth_feature_channels: 256
upsample_channels: 16
fusion: rule
fusion_channels: 16
photometric_scale: 0.1
height: 352
width: 1216
image_mean: [0.485, 0.456, 0.406]
image_std: [0.229, 0.224, 0.225]
