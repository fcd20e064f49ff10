"""Area resize of a large camera frame, in two halves at once.

OpenCV's INTER_AREA at a non-integer ratio (1920x1080 -> 640x192 is 3 x 5.625) runs on one thread: about 7 ms
on a 2-core AVX2 CPU, most of the node's own time at that size (docs/node.md "Real image sizes"). Each output
pixel averages a fixed window of the input, so cutting the output where a window boundary falls on a whole
input row (or column) gives two independent resizes of the same pixels; OpenCV releases the GIL inside
`cv2.resize`, so the two run at once. The result is OpenCV's own, bit for bit
(test/test_runtime_resize.py); frames too small to gain, or without such a cut, take the plain call.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

MIN_SPLIT_PIXELS = 400_000  # below it (640x480 and smaller) the second thread's hand-off costs what it saves

_HELPER = ThreadPoolExecutor(1, thread_name_prefix="objdepth-resize")  # its thread starts on the first split


def whole_cut(n_in: int, n_out: int) -> int | None:
    """The output index k nearest n_out / 2 (0 < k < n_out) whose input boundary k * n_in / n_out is a whole
    pixel, or None when there is none (n_in and n_out coprime). Such k are the multiples of
    n_out / gcd(n_in, n_out), so the smaller part is at least a third of the output."""
    step = n_out // math.gcd(n_in, n_out)
    if step == n_out:
        return None
    return round(n_out / (2 * step)) * step


def area_resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """`cv2.resize(image, size, interpolation=cv2.INTER_AREA)` (size = (w, h)); a large frame that shrinks in
    both directions is done as two halves at once when OpenCV may use more than one thread."""
    out_w, out_h = int(size[0]), int(size[1])
    in_h, in_w = image.shape[:2]
    if (in_w, in_h) == (out_w, out_h):
        return image
    shrinks = in_w >= out_w and in_h >= out_h
    rows, cols = (whole_cut(in_h, out_h), whole_cut(in_w, out_w)) if shrinks else (None, None)
    if in_w * in_h < MIN_SPLIT_PIXELS or cv2.getNumThreads() < 2 or (rows is None and cols is None):
        return cv2.resize(image, (out_w, out_h), interpolation=cv2.INTER_AREA)
    out = np.empty((out_h, out_w) + image.shape[2:], dtype=image.dtype)
    by_rows = rows is not None and (cols is None or min(rows, out_h - rows) / out_h >= min(cols, out_w - cols) / out_w)
    if by_rows:
        cut = rows * in_h // out_h
        first = _HELPER.submit(cv2.resize, image[:cut], (out_w, rows), interpolation=cv2.INTER_AREA)
        out[rows:] = cv2.resize(image[cut:], (out_w, out_h - rows),
                                interpolation=cv2.INTER_AREA).reshape(out[rows:].shape)
        out[:rows] = first.result().reshape(out[:rows].shape)
    else:
        cut = cols * in_w // out_w
        first = _HELPER.submit(cv2.resize, image[:, :cut], (cols, out_h), interpolation=cv2.INTER_AREA)
        out[:, cols:] = cv2.resize(image[:, cut:], (out_w - cols, out_h),
                                   interpolation=cv2.INTER_AREA).reshape(out[:, cols:].shape)
        out[:, :cols] = first.result().reshape(out[:, :cols].shape)
    return out
