# The effective defaults of 'afmap run' (afmap run --print-config prints the same).
# depth.checkpoint defaults to the shipped checkpoints/afnet_cpu.pt of the checkout.
poses: gt
depth:
  source: network
  checkpoint: checkpoints/afnet_cpu.pt
  checkpoint_format: auto
  fusion: checkpoint
  camera: 2
  # sources: {min_baseline: 0.7}   unset: the source frames the checkpoint was trained with
  device: auto
  threads: 0
tsdf:
  voxel_size: 0.1
  trunc_voxels: 4.0
  min_depth: 1.0
  max_depth: 15.0
  block_resolution: 8
  block_count: 4000
  weight_threshold: 1.5
  min_confidence: 0.0
  exclude_dynamic: true
  device: auto
evaluation:
  protocol: afnet
  ground_truth: auto
  instance_masks: null
record:
  enabled: true
  map_every: 20            # the map every 20 frames (10 before benchmarks/RESULTS_viewer.md)
  lidar_stride: 16         # every 16th LiDAR point (4 before)
  map_max_points: 50000    # the logged map is thinned to this (150000 before); map.ply keeps every point
  jpeg_quality: 90         # the camera image as JPEG; null = raw pixels
  depth_encoding: png      # depth and error maps: png | uint16 (metres x 256) | float32
adapt:                     # sequence adaptation (--adapt; afnet/adaptation.py)
  enabled: false
  steps: 150
  max_minutes: 10.0
  lr: 5.0e-05
  batch_size: 2
  layers: decoders
  single_weight: 1.0
  multi_weight: 1.0
  fused_weight: 1.0
  stereo: true
  min_parallax_m: null     # null: the network's sources.min_baseline
  compare_frames: 4
  seed: 0
first_frame: 0
last_frame: null

