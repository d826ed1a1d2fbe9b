"""How a depth map is scored: the protocols and metrics (`depth_metrics`) and the
ground truth a frame is scored against (`ground_truth`)."""
