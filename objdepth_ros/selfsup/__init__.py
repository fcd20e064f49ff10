"""Object-aware view synthesis, photometric losses, cuboid association, static test and scale loss."""
