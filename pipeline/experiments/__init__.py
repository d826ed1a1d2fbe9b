"""The paper's experiments, over many runs or frames: the SLAM-pose table (`slam_table`),
the pose-noise benchmark (`noise_bench`) and real-frame depth scoring (`real_frames`)."""
