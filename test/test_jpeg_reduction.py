"""JPEG decoding at a fraction of the size (libjpeg's DCT scaling), for large compressed camera images."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from objdepth_ros.msgs.convert import array_to_compressed_fields, compressed_to_array, jpeg_reduction


def _msg(arr: np.ndarray, fmt: str) -> SimpleNamespace:
    return SimpleNamespace(**array_to_compressed_fields(arr, fmt, jpeg_quality=95))


@pytest.mark.parametrize("size, covers, want", [
    ((1920, 1080), (640, 192), 2),   # 960x540 covers ObjectNet's 640x192; 480x270 does not
    ((1280, 720), (640, 192), 2),
    ((1242, 375), (640, 192), 1),    # 621 < 640: full size
    ((1280, 720), (320, 96), 4),
    ((5000, 2000), (192, 64), 8),    # 8 is libjpeg's largest
    ((641, 192), (321, 97), 1),      # ceil(641/2) = 321 covers, ceil(192/2) = 96 does not: both must
    ((641, 193), (321, 97), 2),      # libjpeg rounds up
    ((642, 194), (321, 97), 2),
])
def test_the_largest_reduction_that_still_covers_the_networks(size, covers, want):
    assert jpeg_reduction(size, covers) == want


@pytest.mark.parametrize("r", [2, 4, 8])
def test_a_reduced_decode_has_libjpegs_size_and_the_colours_in_order(r):
    h, w = 123, 217  # odd sizes: libjpeg rounds up
    image = np.zeros((h, w, 3), np.uint8)
    image[:, : w // 2] = (220, 30, 40)   # red left half
    image[:, w // 2 :] = (30, 40, 220)   # blue right half
    out = compressed_to_array(_msg(image, "jpeg"), r)
    assert out.shape == (-(-h // r), -(-w // r), 3)
    want = cv2.resize(image, out.shape[1::-1], interpolation=cv2.INTER_AREA)
    inner = np.s_[2:-2, 2 : out.shape[1] // 2 - 2]
    assert np.abs(out[inner].astype(float) - want[inner]).max() < 12  # RGB, not BGR


def test_png_and_grey_jpegs():
    grey = (np.arange(64 * 96) % 251).astype(np.uint8).reshape(64, 96)
    assert compressed_to_array(_msg(np.dstack([grey] * 3), "png"), 4).shape == (64, 96, 3)  # png: no reduction
    assert compressed_to_array(_msg(grey, "jpeg"), 2).shape == (32, 48, 3)  # reduced grey decodes as colour


def test_a_reduction_libjpeg_has_not_is_refused():
    with pytest.raises(ValueError, match="JPEG decode reduction must be 1, 2, 4 or 8, got 3"):
        compressed_to_array(_msg(np.zeros((8, 8, 3), np.uint8), "jpeg"), 3)
