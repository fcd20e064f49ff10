"""Bag schema and I/O, message <-> array conversion, the synthetic world, KITTI, training windows."""
