"""The per-frame perception pipeline shared by the node and offline inference; the online adapter."""
