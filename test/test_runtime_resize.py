"""The node's area resize of large frames in two halves (runtime/resize.py): OpenCV's INTER_AREA, bit for bit."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from objdepth_ros.runtime import resize
from objdepth_ros.runtime.resize import area_resize, whole_cut


@pytest.fixture
def two_opencv_threads():
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    yield
    cv2.setNumThreads(before)


def test_whole_cut_by_hand():
    assert whole_cut(1080, 192) == 96  # 96 * 5.625 = 540 rows
    assert whole_cut(375, 192) == 128  # multiples of 64 (250 rows); the middle, 96, gives 187.5
    assert whole_cut(1242, 640) == 320  # 621 columns
    assert whole_cut(720, 192) == 96  # 360
    assert whole_cut(377, 192) is None  # coprime: no row of the output starts on a whole input row
    assert whole_cut(10, 8) == 4
    assert whole_cut(4, 12) == 6  # multiples of 12 / gcd(4, 12) = 3


@pytest.mark.parametrize("in_size", [(1242, 375), (1280, 720), (1920, 1080), (3840, 2160), (1241, 377), (1224, 370)])
@pytest.mark.parametrize("out_size", [(640, 192), (192, 64), (320, 96)])
def test_area_resize_is_opencvs_bit_for_bit(in_size, out_size, two_opencv_threads):
    rng = np.random.default_rng(in_size[0] + out_size[0])
    colour = rng.integers(0, 256, (in_size[1], in_size[0], 3), dtype=np.uint8)
    grey = colour[..., 0].copy()
    for image in (colour, grey):
        got = area_resize(image, out_size)
        want = cv2.resize(image, out_size, interpolation=cv2.INTER_AREA)
        assert got.shape == want.shape and got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


def _count_resizes(monkeypatch) -> list[tuple[int, int]]:
    calls: list[tuple[int, int]] = []
    real = cv2.resize

    def counting(src, dsize, *args, **kwargs):
        calls.append((src.shape[1], src.shape[0]))
        return real(src, dsize, *args, **kwargs)

    monkeypatch.setattr(resize.cv2, "resize", counting)
    return calls


def test_a_large_frame_is_resized_in_two_halves(monkeypatch, two_opencv_threads):
    calls = _count_resizes(monkeypatch)
    area_resize(np.zeros((1080, 1920, 3), np.uint8), (640, 192))
    assert sorted(calls) == [(1920, 540), (1920, 540)]  # rows 0-95 and 96-191 of the output
    calls.clear()
    area_resize(np.zeros((375, 1242, 3), np.uint8), (640, 192))
    assert sorted(calls) == [(621, 375), (621, 375)]  # the columns balance better than rows 64 / 128


def test_small_frames_upscaling_no_cut_or_one_thread_take_the_plain_call(monkeypatch, two_opencv_threads):
    calls = _count_resizes(monkeypatch)
    for image, size in ((np.zeros((480, 640, 3), np.uint8), (320, 96)),  # below MIN_SPLIT_PIXELS
                        (np.zeros((377, 1241, 3), np.uint8), (640, 192)),  # no whole cut
                        (np.zeros((720, 1280, 3), np.uint8), (2560, 1440))):  # upscaling
        calls.clear()
        area_resize(image, size)
        assert calls == [(image.shape[1], image.shape[0])]
    cv2.setNumThreads(1)
    calls.clear()
    area_resize(np.zeros((1080, 1920, 3), np.uint8), (640, 192))
    assert calls == [(1920, 1080)]


def test_the_same_size_is_returned_as_is():
    image = np.zeros((192, 640, 3), np.uint8)
    assert area_resize(image, (640, 192)) is image
