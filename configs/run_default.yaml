# The effective defaults of 'afmap run' (afmap run --print-config prints the same).
# depth.checkpoint defaults to the shipped checkpoints/afnet_cpu.pt of the checkout.
poses: gt
depth:
  source: network
  checkpoint: checkpoints/afnet_cpu.pt
  checkpoint_format: auto
  fusion: checkpoint
  camera: 2
  device: auto
  threads: 0
tsdf:
  voxel_size: 0.1
  trunc_voxels: 4.0
  depth_min: 1.0
  depth_max: 15.0
  block_resolution: 8
  block_count: 60000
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
  map_every: 10
  lidar_stride: 4
  map_max_points: 150000   # the logged map is thinned to this; map.ply keeps every point
first_frame: 0
last_frame: null

