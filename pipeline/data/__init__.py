"""Where sequences come from: sequence specs (`sequence_spec.open_sequence`: a folder, a raw
drive or `synth:SEED`), the synthetic generator (`synth/`) and the KITTI-layout writers.
The readers themselves are in `afmap_core` (the pose sources read them too)."""
