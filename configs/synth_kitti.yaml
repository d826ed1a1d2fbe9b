# A KITTI-sized synthetic sequence: 1241x376 images at 10 Hz, all four cameras and the LiDAR.
# afmap synth --config configs/synth_kitti.yaml --out data/synth
seed: 0
frames: 200
width: 1241
height: 376
cameras: [0, 1, 2, 3]
lidar: true
moving_cars: 8
scanner:
  beams: 64
  columns: 2048
  max_range: 100.0
  range_noise: 0.01
world:
  parked_cars: 0.6
  trees: 0.5
  low_texture: 0.2
  max_speed: 11.0
  stop: true
