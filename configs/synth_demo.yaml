# The demo's synthetic sequence: small images so that the whole demo runs in minutes on a CPU.
# afmap synth --config configs/synth_demo.yaml --out runs/demo/data
seed: 0
frames: 100
width: 640
height: 192
cameras: [0, 1, 2, 3]
lidar: true
moving_cars: 8
