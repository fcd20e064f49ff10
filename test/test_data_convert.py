"""Message <-> array conversion: every encoding, row padding, byte order, compressed images, CameraInfo."""

from __future__ import annotations

import array
import struct
import zlib
from types import SimpleNamespace

import numpy as np
import pytest

from objdepth_ros.msgs import convert
from objdepth_ros.msgs.convert import (
    array_to_compressed_fields,
    array_to_image_fields,
    camera_info_fields,
    camera_info_to_K,
    compressed_to_array,
    image_to_array,
    matrix_to_translation_quaternion,
    pose_to_matrix,
    scale_camera_info,
    split_stamp,
    stamp_to_ns,
)

RNG = np.random.default_rng(7)
H, W = 5, 7


def _msg(**fields) -> SimpleNamespace:
    return SimpleNamespace(**fields)


def _arrays() -> dict[str, np.ndarray]:
    return {
        "rgb8": RNG.integers(0, 256, (H, W, 3), dtype=np.uint8),
        "bgr8": RNG.integers(0, 256, (H, W, 3), dtype=np.uint8),
        "mono8": RNG.integers(0, 256, (H, W), dtype=np.uint8),
        "mono16": RNG.integers(0, 65536, (H, W), dtype=np.uint16),
        "16UC1": RNG.integers(0, 65536, (H, W), dtype=np.uint16),
        "32FC1": RNG.uniform(0.1, 80.0, (H, W)).astype(np.float32),
    }


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "mono16", "16UC1", "32FC1"])
@pytest.mark.parametrize("pad", [0, 3])
@pytest.mark.parametrize("bigendian", [False, True])
def test_image_round_trip_every_encoding_with_padding_and_byte_order(encoding, pad, bigendian):
    arr = _arrays()[encoding]
    packed = arr.dtype.itemsize * (3 if arr.ndim == 3 else 1) * W
    fields = array_to_image_fields(arr, encoding, step=packed + pad, is_bigendian=bigendian)
    assert (fields["height"], fields["width"], fields["step"]) == (H, W, packed + pad)
    assert fields["is_bigendian"] == int(bigendian) and fields["data"].size == H * (packed + pad)
    # padding bytes must be ignored on reading, whatever they hold
    data = fields["data"].reshape(H, packed + pad).copy()
    data[:, packed:] = 0xAB
    # rclpy hands uint8[] over as array.array, rosbags as NumPy: both decode the same
    for payload in (data.reshape(-1), array.array("B", data.tobytes()), data.tobytes()):
        back = image_to_array(_msg(**{**fields, "data": payload}), raw=True)
        assert back.dtype == arr.dtype.newbyteorder("=") and back.shape == arr.shape
        np.testing.assert_array_equal(back, arr)


def test_bgr8_bytes_are_reordered_to_rgb():
    msg = _msg(height=1, width=2, encoding="bgr8", is_bigendian=0, step=6, data=bytes([1, 2, 3, 4, 5, 6]))
    np.testing.assert_array_equal(image_to_array(msg), [[[3, 2, 1], [6, 5, 4]]])
    fields = array_to_image_fields(np.array([[[3, 2, 1], [6, 5, 4]]], np.uint8), "bgr8")
    assert fields["data"].tolist() == [1, 2, 3, 4, 5, 6]


def test_16uc1_is_millimetres_with_zero_invalid():
    big = _msg(height=1, width=3, encoding="16UC1", is_bigendian=1, step=6, data=struct.pack(">3H", 1500, 0, 65535))
    np.testing.assert_array_equal(image_to_array(big), np.array([[1.5, np.nan, 65.535]], np.float32))
    np.testing.assert_array_equal(image_to_array(big, raw=True), [[1500, 0, 65535]])
    # float metres in: NaN / inf / <= 0 become 0 (invalid), the rest rounds to millimetres
    fields = array_to_image_fields(np.array([[1.5004, np.nan, np.inf, -2.0, 0.0]]), "16UC1")
    assert struct.unpack("<5H", fields["data"].tobytes()) == (1500, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="65.535 m.*32FC1"):
        array_to_image_fields(np.array([[70.0]]), "16UC1")


def test_32fc1_keeps_nan_and_reads_big_endian():
    msg = _msg(height=1, width=2, encoding="32FC1", is_bigendian=1, step=8, data=struct.pack(">2f", 2.5, np.nan))
    np.testing.assert_array_equal(image_to_array(msg), np.array([[2.5, np.nan]], np.float32))
    little = array_to_image_fields(np.array([[2.5, np.nan]]), "32FC1")
    assert little["data"].tobytes() == struct.pack("<2f", 2.5, np.nan)


def test_image_errors_name_the_field():
    good = array_to_image_fields(np.zeros((2, 3, 3), np.uint8), "rgb8")
    with pytest.raises(ValueError, match=r"Image.encoding 'yuv422' is not supported.*rgb8"):
        image_to_array(_msg(**{**good, "encoding": "yuv422"}))
    with pytest.raises(ValueError, match=r"Image.step is 8 bytes but one rgb8 row of width 3 needs 9"):
        image_to_array(_msg(**{**good, "step": 8}))
    with pytest.raises(ValueError, match=r"Image.data has 17 bytes but Image.height \* Image.step = 2 \* 9 = 18"):
        image_to_array(_msg(**{**good, "data": good["data"][:17]}))
    with pytest.raises(ValueError, match=r"Image.height x Image.width is 0 x 3"):
        image_to_array(_msg(**{**good, "height": 0, "data": b""}))
    with pytest.raises(ValueError, match=r"encoding 'rgb8' must be \(H, W, 3\), got shape \(2, 3\)"):
        array_to_image_fields(np.zeros((2, 3), np.uint8), "rgb8")
    with pytest.raises(ValueError, match=r"'mono16' must have dtype uint16, got float32"):
        array_to_image_fields(np.zeros((2, 3), np.float32), "mono16")
    with pytest.raises(ValueError, match=r"'32FC1' must be floating point"):
        array_to_image_fields(np.zeros((2, 3), np.uint16), "32FC1")
    with pytest.raises(ValueError, match=r"step 5 is smaller than one packed mono16 row of width 3 \(6 bytes\)"):
        array_to_image_fields(np.zeros((2, 3), np.uint16), "mono16", step=5)
    with pytest.raises(ValueError, match=r"encoding 'nv12' is not supported"):
        array_to_image_fields(np.zeros((2, 3), np.uint8), "nv12")


@pytest.mark.parametrize(
    "arr",
    [
        RNG.integers(0, 256, (6, 9, 3), dtype=np.uint8),
        RNG.integers(0, 256, (6, 9), dtype=np.uint8),
        RNG.integers(0, 65536, (6, 9), dtype=np.uint16),
    ],
    ids=["rgb", "mono8", "mono16"],
)
def test_png_round_trip_is_lossless(arr):
    fields = array_to_compressed_fields(arr, "png")
    assert "png" in fields["format"]
    back = compressed_to_array(_msg(format=fields["format"], data=array.array("B", fields["data"].tobytes())))
    assert back.dtype == arr.dtype
    np.testing.assert_array_equal(back, arr)


def _png_file(pixels: np.ndarray, colour_type: int, palette: bytes = b"") -> bytes:
    """A PNG written by hand (PNG spec: IHDR, optional PLTE, one zlib IDAT of filter-0 rows, IEND), so that
    each colour type is covered, also those OpenCV cannot write."""
    h, w = pixels.shape[:2]
    depth = 16 if pixels.dtype == np.uint16 else 8
    rows = pixels.astype(">u2") if depth == 16 else pixels
    raw = b"".join(b"\x00" + rows[y].tobytes() for y in range(h))

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour_type, 0, 0, 0)
    plte = chunk(b"PLTE", palette) if palette else b""
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + plte + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


PALETTE = RNG.integers(0, 256, (4, 3), dtype=np.uint8)
INDICES = RNG.integers(0, 4, (5, 7), dtype=np.uint8)
PNG_KINDS = {  # name: (file, the pixels compressed_to_array must return)
    "rgb8": (_png_file(RGB := RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8), 2), RGB),
    "rgba8": (_png_file(RGBA := RNG.integers(0, 256, (5, 7, 4), dtype=np.uint8), 6), RGBA[..., :3]),
    "rgb16": (_png_file(RGB16 := RNG.integers(0, 65536, (5, 7, 3), dtype=np.uint16), 2), RGB16),
    "mono8": (_png_file(GREY := RNG.integers(0, 256, (5, 7), dtype=np.uint8), 0), GREY),
    "mono16": (_png_file(GREY16 := RNG.integers(0, 65536, (5, 7), dtype=np.uint16), 0), GREY16),
    "palette": (_png_file(INDICES, 3, PALETTE.tobytes()), PALETTE[INDICES]),
    "grey+alpha": (_png_file(LA := RNG.integers(0, 256, (5, 7, 2), dtype=np.uint8), 4), np.repeat(LA[..., :1], 3, 2)),
}


@pytest.mark.parametrize("kind", list(PNG_KINDS))
def test_both_png_decoders_give_the_same_pixels(kind, monkeypatch):
    """libspng (pyspng, where installed) and OpenCV return the same array for every PNG colour type; grey +
    alpha, which libspng refuses, falls back to OpenCV."""
    pytest.importorskip("pyspng")
    data, expected = PNG_KINDS[kind]
    msg = _msg(format="png", data=array.array("B", data))
    fast = compressed_to_array(msg)
    assert convert.pyspng is not None
    monkeypatch.setattr(convert, "pyspng", None)
    plain = compressed_to_array(msg)
    for got in (fast, plain):
        assert got.dtype == expected.dtype and got.shape == expected.shape
        np.testing.assert_array_equal(got, expected)


def test_jpeg_round_trip_keeps_colour_order():
    arr = np.zeros((16, 16, 3), np.uint8)
    arr[..., 0] = 200  # pure red: a channel swap would show up as blue
    fields = array_to_compressed_fields(arr, "jpeg", jpeg_quality=95)
    assert fields["format"] == "rgb8; jpeg compressed bgr8"
    back = compressed_to_array(_msg(**fields))
    assert np.abs(back.astype(int) - arr).max() <= 3


def test_compressed_errors_name_the_field():
    with pytest.raises(ValueError, match=r"CompressedImage.format 'tiff' is not supported; expected png or jpeg"):
        compressed_to_array(_msg(format="tiff", data=b"xx"))
    with pytest.raises(ValueError, match=r"CompressedImage.data \(4 bytes\) does not decode as 'png'"):
        compressed_to_array(_msg(format="png", data=b"nope"))
    with pytest.raises(ValueError, match=r"CompressedImage.data is empty"):
        compressed_to_array(_msg(format="jpeg", data=b""))
    with pytest.raises(ValueError, match=r"a jpeg CompressedImage takes"):
        array_to_compressed_fields(np.zeros((2, 2), np.uint16), "jpeg")


K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])


def test_camera_info_K_prefers_p_of_the_rectified_image():
    P = np.hstack([K * [[1.01], [1.0], [1.0]], [[44.857], [0.216], [0.0027]]])
    fields = camera_info_fields(K, 1242, 375, P=P)
    np.testing.assert_array_equal(camera_info_to_K(_msg(**fields)), P[:, :3])
    # P unset (all zero): fall back to k
    np.testing.assert_array_equal(camera_info_to_K(_msg(**{**fields, "p": np.zeros(12)})), K)
    defaults = camera_info_fields(K, 1242, 375)
    assert defaults["distortion_model"] == "plumb_bob" and defaults["d"].tolist() == [0.0] * 5
    np.testing.assert_array_equal(defaults["r"], np.eye(3).ravel())
    np.testing.assert_array_equal(defaults["p"].reshape(3, 4), np.hstack([K, np.zeros((3, 1))]))


def test_camera_info_errors_name_the_field():
    fields = camera_info_fields(K, 1242, 375)
    with pytest.raises(ValueError, match="CameraInfo.k and CameraInfo.p have fx = 0: the camera is uncalibrated"):
        camera_info_to_K(_msg(**{**fields, "k": np.zeros(9), "p": np.zeros(12)}))
    with pytest.raises(ValueError, match="CameraInfo.p must have 12 values, got 9"):
        camera_info_to_K(_msg(**{**fields, "p": np.zeros(9)}))
    with pytest.raises(ValueError, match="K must be a finite 3x3 intrinsics matrix"):
        camera_info_fields(np.eye(3) * [0.0, 1, 1], 10, 10)
    with pytest.raises(ValueError, match="width x height must be positive"):
        camera_info_fields(K, 0, 10)


def test_scale_camera_info_scales_k_and_p_like_image_proc_resize():
    P = np.array([[700.0, 0, 600, -380.0], [0, 710.0, 170, 2.0], [0, 0, 1, 0.003]])
    msg = _msg(**camera_info_fields(K, 1242, 375, P=P))
    out = scale_camera_info(msg, 621, 150)  # sx = 0.5, sy = 0.4
    assert (out["width"], out["height"]) == (621, 150)
    np.testing.assert_allclose(out["k"].reshape(3, 3),
                               [[360.76885, 0, 304.77965], [0, 288.61508, 69.1416], [0, 0, 1]], rtol=1e-12)
    np.testing.assert_allclose(out["p"].reshape(3, 4),
                               [[350.0, 0, 300, -190.0], [0, 284.0, 68, 0.8], [0, 0, 1, 0.003]], rtol=1e-12)
    np.testing.assert_array_equal(out["r"], msg.r)
    with pytest.raises(ValueError, match="CameraInfo.width x CameraInfo.height is 0 x 375"):
        scale_camera_info(_msg(**{**camera_info_fields(K, 1242, 375), "width": 0}), 10, 10)


def test_stamps_split_and_join():
    assert split_stamp(1_234_567_890_123) == (1234, 567_890_123)
    assert stamp_to_ns(_msg(sec=1234, nanosec=567_890_123)) == 1_234_567_890_123
    with pytest.raises(ValueError, match="stamp must be >= 0 ns"):
        split_stamp(-1)


def test_pose_round_trip_and_rejects_non_rotations():
    a = 0.9
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]
    T[:3, 3] = [1.0, -2.0, 3.5]
    t, q = matrix_to_translation_quaternion(T)
    np.testing.assert_allclose(q, [np.sin(a / 2), 0, 0, np.cos(a / 2)], atol=1e-15)
    pose = _msg(position=_msg(x=t[0], y=t[1], z=t[2]), orientation=_msg(x=q[0], y=q[1], z=q[2], w=q[3]))
    np.testing.assert_allclose(pose_to_matrix(pose), T, atol=1e-15)
    with pytest.raises(ValueError, match="not a proper rotation"):
        matrix_to_translation_quaternion(np.diag([1.0, 1.0, -1.0, 1.0]))
