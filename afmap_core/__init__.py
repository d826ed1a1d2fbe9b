"""The ground floor every other package stands on; it imports none of them.

- `errors`: the project's exceptions (`AfmapError`, `DataError`, `ConfigError`, ...).
- `atomic`: files written whole or not at all; `locks`: run-folder locks.
- `geometry`: projections, resizing with intrinsics, LiDAR depth.
- `calibration`, `kitti_io`, `kitti`, `kitti_raw`: the KITTI-layout readers, whose
  `KittiSequence` / `KittiRawDrive` frames every stage consumes (pose sources included);
  `image_folder`: a folder of images with one intrinsics file (`afmap depth --images`).
- `provenance`: hashes, versions and the code version that reports and manifests name;
  `device`: the torch device for a config's name.
"""
