"""The mapping run and its stages: the windowed depth stage (`depth_stage`), the TSDF map
(`tsdf`), the rerun recording (`recording`), the resumable run folder (`run_outputs`),
the run itself (`mapping_run.MappingRun`) and its per-frame stages (`frame_stages`:
estimate, evaluate, fuse, record over a `FrameResult`), the depth export (`depth_export`) and many runs
at once on Ray (`batch`)."""
