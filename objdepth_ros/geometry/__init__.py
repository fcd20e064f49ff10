"""Cameras, SE(3), cuboids, projections, IoU; all in the camera optical frame (x right, y down, z forward)."""
