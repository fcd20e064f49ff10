"""Pictures and videos of depth, cuboids and ego-motion.

- `colormaps`: colorized depth (the image the node publishes on ~/depth_colormap), signed-error maps,
  colour bars;
- `cuboids`: cuboids projected into an image, labels;
- `topview`: the bird's-eye view with box footprints and camera paths;
- `panels`: one frame as a panel (image + cuboids, depth, error, top view), contact sheets, PNG writing;
- `video`: H.264 MP4 writing (imageio-ffmpeg);
- `render`: `visualize_bag`, a prediction or ground-truth bag into panels, a contact sheet and a video.

Class colours are `class_colours`, shared with the RViz markers. The drawing functions are pure (arrays
in, RGB uint8 arrays out) so tests can check pixels. This package imports nothing of its own on import, so
`runtime` may import `viz.colormaps` without pulling in the bag readers.
"""
