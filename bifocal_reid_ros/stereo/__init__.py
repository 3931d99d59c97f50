"""Stereo matching (SGM), disparity to 3D points, accuracy evaluation and benchmarks."""
