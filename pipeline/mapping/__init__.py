"""The mapping run and its stages, one concept a module:

- `mapping_run.MappingRun`: one run of a sequence (its collaborators, the depth network and
  the pose source, passed in or built from the config), `run_identity` what makes two runs
  the same run, `run_outputs.RunFolder` the resumable run folder and every file in it;
- `frame_stages`: estimate, evaluate, fuse, record over a `FrameResult` (the windowed depth
  estimator is `afnet.sequence.SequenceDepthEstimator`), `tsdf` the TSDF map,
  `dynamic_regions` the moving objects' masks, `adaptation_stage` the sequence adaptation;
- the rerun recording: `recording_layout` (entities and blueprint), `recording` (the
  writer), `recording_reader` (reading back), `recording_checks` (what a recording lacks),
  `rrd_sink` (the bounded file sink), and `viewer` (`afmap view`: the native and web
  viewers and the side-by-side comparison);
- `depth_export` (`afmap depth`), and many runs at once on Ray: `batch` (the runs),
  `ray_workers` (reaching Ray, a worker's kept models).
"""
