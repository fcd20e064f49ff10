"""DepthNet, PoseNet, ObjectNet and their checkpoints."""
