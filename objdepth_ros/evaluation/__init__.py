"""Depth, odometry and 3D detection metrics to the published protocols."""
