"""The synthetic driving world: scene configuration, the procedural scene, the ray-cast renderer, textures,
and drives as `Frame`s with exact ground truth."""
