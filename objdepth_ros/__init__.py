"""objdepth_ros: 3D-object-aided self-supervised monocular depth, cuboids and metric ego-motion."""

__version__ = "0.1.0"
