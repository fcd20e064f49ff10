"""MP4 video as H.264 (yuv420p, faststart), so it plays in a browser; encoded by the ffmpeg that the
imageio-ffmpeg package ships (a dependency of objdepth_ros)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

MISSING_ENCODER = ("writing video needs the imageio-ffmpeg package (H.264 encoder): "
                   "pip install imageio-ffmpeg, or run without --video")


def _ffmpeg_writer(path: Path, size: tuple[int, int], fps: float):
    try:
        import imageio_ffmpeg
    except ImportError as err:
        raise RuntimeError(MISSING_ENCODER) from err
    writer = imageio_ffmpeg.write_frames(
        str(path), size, fps=fps, codec="libx264", pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
        macro_block_size=2, output_params=["-movflags", "+faststart"], ffmpeg_log_level="error",
    )
    writer.send(None)  # starts ffmpeg
    return writer


class VideoWriter:
    """H.264 MP4 writer that appears at `path` only on a clean close; frames are resized to the first's size
    (rounded up to even sizes, as yuv420p needs)."""

    def __init__(self, path: str | Path, fps: float = 10.0):
        self.path = Path(path)
        self.fps = fps
        self.frames = 0
        self._size: tuple[int, int] | None = None
        self._writer = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")

    def write(self, rgb: np.ndarray) -> None:
        if self._writer is None:
            h, w = rgb.shape[:2]
            self._size = (w + w % 2, h + h % 2)  # the encoder wants even sizes
            self._writer = _ffmpeg_writer(self._tmp, self._size, self.fps)
        frame = np.ascontiguousarray(cv2.resize(rgb, self._size, interpolation=cv2.INTER_AREA), dtype=np.uint8)
        self._writer.send(frame)
        self.frames += 1

    def close(self, keep: bool = True) -> None:
        if self._writer is not None:
            try:
                self._writer.close()  # flushes and waits for ffmpeg
            finally:
                self._writer = None
        if keep and self.frames:
            os.replace(self._tmp, self.path)
        else:
            self._tmp.unlink(missing_ok=True)
