"""KITTI: the published file formats (calibration, OXTS, velodyne, tracklets, object labels), split lists,
raw drives and the object benchmark converted to bags, and synthetic drives written in the raw layout."""
