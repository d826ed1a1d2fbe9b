"""The mapping run and its stages: the windowed depth stage (`depth_stage`), the TSDF map
(`tsdf`), the rerun recording (`recording`), the resumable run folder (`run_outputs`),
the run itself (`mapping_run.MappingRun`), the depth export (`depth_export`) and many runs
at once on Ray (`batch`)."""
