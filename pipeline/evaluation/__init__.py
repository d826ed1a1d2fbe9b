"""How a depth map is scored: the protocols and metrics (`depth_metrics`), the
ground truth a frame is scored against (`ground_truth`), the per-frame rows, means
and CSV of a scored set of frames (`frame_scoring`) and the figures per ground-truth
depth band of the probes and the matching stage (`depth_bands`)."""
