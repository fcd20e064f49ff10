"""objdepth viz: cuboids land on their projected corners, colours mean what the legend says, files appear."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.class_colours import CLASS_COLOURS, class_colour
from objdepth_ros.cli import main
from objdepth_ros.geometry.camera import scale_intrinsics
from objdepth_ros.geometry.cuboid import BOX_EDGES, box_corners, project_points
from objdepth_ros.records import Frame, ObjectBox, Prediction
from objdepth_ros.viz.colormaps import colorize_depth, colorize_error, depth_lut, error_lut
from objdepth_ros.viz.cuboids import draw_cuboids
from objdepth_ros.viz.panels import BAND, contact_sheet, depth_error, render_panel
from objdepth_ros.viz.topview import BevView, birds_eye_view

W, H = 96, 64
K = np.array([[60.0, 0, 47.5], [0, 60.0, 31.5], [0, 0, 1]])
GREY = 90
CAR = CLASS_COLOURS["Car"]
STAMP0 = 1_600_000_000_000_000_000


def _car(center=(1.0, 0.3, 12.0), ry=0.4, track=7, moving=True) -> ObjectBox:
    return ObjectBox("Car", track, np.array(center, float), np.array([4.0, 1.5, 1.8]), ry,
                     np.array([0.0, 0.0, 10.0, 10.0]), moving=moving)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points p (N, 2) to the segment a-b."""
    d = b - a
    t = np.clip(((p - a) @ d) / max(float(d @ d), 1e-12), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * d), axis=1)


def _drawn_near_edges(before: np.ndarray, after: np.ndarray, uv: np.ndarray, tol: float) -> bool:
    """Every changed pixel lies within `tol` pixels of a projected box edge (or front-face diagonal)."""
    changed = np.argwhere(np.any(before != after, axis=2))[:, ::-1].astype(float)  # (u, v)
    segments = [*BOX_EDGES.tolist(), (0, 5), (1, 4)]
    dist = np.min([_segment_distance(changed, uv[i], uv[j]) for i, j in segments], axis=0)
    return bool(len(changed)) and float(dist.max()) <= tol


def test_cuboid_edges_land_on_the_projected_corners_and_nowhere_else():
    image = np.full((H, W, 3), GREY, np.uint8)
    car = _car()
    out = draw_cuboids(image, [car], K, thickness=1, labels=False)
    uv = project_points(box_corners(car.center, car.size, car.rotation_y), K)
    assert np.all((uv >= 0) & (uv < [W, H])), "the test box must be fully in view"
    for u, v in uv:
        assert tuple(out[int(round(v)), int(round(u))]) == CAR
    assert _drawn_near_edges(image, out, uv, tol=1.0)
    centre = project_points(car.center[None], K)[0]  # the box's centre projects between the edges
    if min(_segment_distance(centre[None], uv[i], uv[j])[0] for i, j in BOX_EDGES.tolist()) > 2:
        assert tuple(out[int(round(centre[1])), int(round(centre[0]))]) == (GREY,) * 3
    assert np.array_equal(image, np.full((H, W, 3), GREY, np.uint8)), "the input must not be modified"


def test_label_says_track_and_motion_above_the_box_and_colours_follow_the_class():
    image = np.zeros((H, W, 3), np.uint8)
    near = _car(center=(0.0, 0.5, 5.0), ry=0.0)  # about 20 px tall: labelled
    out = draw_cuboids(image, [near], K, labels=True)
    uv = project_points(box_corners(near.center, near.size, near.rotation_y), K)
    top = int(np.floor(uv[:, 1].min()))
    assert np.any(out[:top - 1] != 0), "the label is drawn above the box"
    assert np.any(out[:top - 1, :, 0] > 200) and not np.any(np.all(out[top - 1:] == 255, axis=2))
    assert class_colour("Pedestrian") == CLASS_COLOURS["Pedestrian"]
    assert class_colour("Bus") == class_colour("Bus") and class_colour("Bus") != CAR


def test_edges_behind_the_camera_are_clipped_not_drawn_backwards():
    image = np.zeros((H, W, 3), np.uint8)
    behind = _car(center=(0.0, 0.0, -10.0))
    assert np.array_equal(draw_cuboids(image, [behind], K), image)
    straddling = _car(center=(1.0, 0.0, 1.5), ry=np.pi / 2)  # length along z: from z = -0.5 to 3.5
    out = draw_cuboids(image, [straddling], K, labels=False)
    corners = box_corners(straddling.center, straddling.size, straddling.rotation_y)
    uv = project_points(corners[corners[:, 2] > 1.0], K)
    assert len(uv) == 4 and np.all((uv > 0) & (uv < [W - 1, H - 1]))
    for u, v in uv:
        assert tuple(out[int(round(v)), int(round(u))]) == CAR
    # every point of the box has x >= 0.1 m, so in front of the camera it projects right of the centre column;
    # a corner behind the camera projected without clipping would land on the left
    assert not out[:, : int(K[0, 2])].any()


def test_depth_colormap_near_is_warm_and_legend_runs_far_to_near():
    depth = np.tile(np.linspace(2.0, 70.0, 32, dtype=np.float32), (4, 1))
    rgb = colorize_depth(depth).astype(int)
    near, far = rgb[0, 0], rgb[0, -1]
    assert near[0] > near[2] and near.sum() > far.sum() + 200, (near, far)
    lut = depth_lut(80.0)
    assert lut[-1].sum() > lut[0].sum() + 300 and lut[-1][0] > lut[-1][2]


def test_depth_colormap_spans_max_depth_to_the_95th_percentile_of_inverse_depth():
    # pixels at 1..100 m with three invalid ones (NaN, negative, infinite) at 1, 2 and 100 m: 97 valid
    # inverse depths 1/99..1/3. Their 95th percentile (rank 0.95 * 96 = 91.2 in ascending order) lies between
    # 1/8 and 1/7 m^-1, so 7 m and nearer get the colormap's top colour, 8 m not; max_depth its bottom one
    depth = np.arange(1.0, 101.0, dtype=np.float32).reshape(10, 10)
    depth[0, 0], depth[0, 1], depth[9, 9] = np.nan, -2.0, np.inf
    rgb = colorize_depth(depth, max_depth=97.0)
    top, bottom = depth_lut(97.0)[-1], depth_lut(97.0)[0]
    assert (rgb[0, 0] == 0).all() and (rgb[0, 1] == 0).all() and (rgb[9, 9] == 0).all()
    valid = np.isfinite(depth) & (depth > 0)
    assert (rgb[valid & (depth <= 7.0)] == top).all()
    assert not (rgb[valid & (depth >= 8.0)] == top).all(-1).any()
    assert (rgb[9, 6] == bottom).all()  # 97 m: 1 / max_depth
    assert rgb.dtype == np.uint8 and rgb.flags.c_contiguous


def test_error_map_is_signed_relative_error_with_a_diverging_map():
    gt = np.full((8, 12), 10.0, np.float32)
    gt[0, 0] = np.nan
    pred = np.full((4, 6), 12.5, np.float32)  # 25 % too far everywhere
    rel, abs_rel = depth_error(pred, gt)
    assert np.isnan(rel[0, 0]) and np.allclose(rel[1:], 0.25) and abs_rel == pytest.approx(0.25)
    rgb = colorize_error(np.array([[-0.5, 0.0, 0.5, np.nan]], np.float32), max_rel=0.5)
    blue, white, red, none = rgb[0].astype(int)
    assert blue[2] > blue[0] + 50 and red[0] > red[2] + 50 and min(white) > 200 and not none.any()
    assert tuple(colorize_error(np.array([[0.25]]), 0.5)[0, 0]) == tuple(error_lut()[191])


def test_birds_eye_view_puts_boxes_and_the_path_where_they_are():
    view = BevView(forward=40, back=20, lateral=15, grid=100)
    height = 120  # 2 px per metre
    path = []
    for k in range(6):  # driving straight ahead 1 m per frame: the past lies behind the camera
        T = np.eye(4)
        T[2, 3] = k
        path.append(T)
    box = _car(center=(5.0, 0.0, 20.0), ry=0.0, moving=False)
    img = birds_eye_view(height, pred_objects=[box], pred_path=path, view=view)
    assert img.shape == (120, 60, 3)
    u0, v0 = 15 * 2, 40 * 2  # the camera
    assert tuple(img[v0 + 6, u0]) == (0, 230, 230), "the path 3 m behind the camera"
    x, z = 5.0 + 2.0, 20.0  # front edge of the footprint (+x is the box's length axis at ry = 0)
    assert tuple(img[int((40 - z) * 2), int((x + 15) * 2)]) == CAR
    assert tuple(img[int((40 - 35) * 2), u0 + 20]) != CAR


def test_contact_sheet_grid():
    images = [np.full((20, 40, 3), 30 * k, np.uint8) for k in range(5)]
    sheet = contact_sheet(images, columns=2, tile_width=40, gap=4)
    assert sheet.shape == (3 * 24 + 4, 2 * 44 + 4, 3)
    assert tuple(sheet[4 + 24 + 5, 4 + 44 + 5]) == (90, 90, 90)  # row 1, column 1 = image 3


# ------------------------------------------------------------------------------------------ bags


def _frames(n: int) -> list[Frame]:
    frames = []
    for k in range(n):
        depth = np.full((H, W), 20.0, np.float32)
        depth[: H // 3] = np.nan  # sky
        T = np.eye(4)
        T[2, 3] = float(k)
        frames.append(Frame(STAMP0 + k * 100_000_000, "camera", np.full((H, W, 3), GREY, np.uint8), K.copy(),
                            depth=depth, instances=np.zeros((H, W), np.uint16), objects=[_car(track=3)],
                            T_odom_camera=T))
    return frames


def _write_gt(path, frames):
    with BagWriter(path) as bag:
        for f in frames:
            bag.write_frame(f)


def _video_frames(path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


def test_viz_of_a_ground_truth_bag_writes_panels_sheet_and_video(tmp_path):
    frames = _frames(5)
    _write_gt(tmp_path / "gt", frames)
    out = tmp_path / "viz"
    assert main(["viz", str(tmp_path / "gt"), "--out", str(out), "--video"]) == 0
    pngs = sorted(p.name for p in (out / "frames").iterdir())
    assert pngs == [f"frame_{k:06d}.png" for k in range(5)]
    assert (out / "contact_sheet.png").is_file()
    assert _video_frames(out / "video.mp4") == 5
    panel = cv2.imread(str(out / "frames" / "frame_000002.png"))[..., ::-1]
    assert panel.shape[0] == 2 * (H + BAND)  # image + depth, no error map without predictions
    car = frames[2].objects[0]
    uv = project_points(box_corners(car.center, car.size, car.rotation_y), K)
    for u, v in uv:  # the overlay lands on the projected ground-truth corners (PNG is lossless)
        assert tuple(panel[BAND + int(round(v)), int(round(u))]) == CAR
    image_tile = panel[BAND:BAND + H, :W]
    assert _drawn_near_edges(np.full_like(image_tile, GREY), image_tile, uv, tol=1.6)
    again = main(["viz", str(tmp_path / "gt"), "--out", str(out)])
    assert again == 1, "existing frames are not replaced without --overwrite"
    assert main(["viz", str(tmp_path / "gt"), "--out", str(out), "--overwrite", "--every", "2"]) == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == [f"frame_{k:06d}.png" for k in (0, 2, 4)]


def test_viz_of_predictions_with_ground_truth_shows_error_and_both_boxes(tmp_path, capsys):
    frames = _frames(4)
    _write_gt(tmp_path / "gt", frames)
    with BagWriter(tmp_path / "pred") as bag:
        for f in frames[1:]:  # the first frame has no prediction; pairing is by stamp
            T = f.T_odom_camera.copy()
            moved = _car(center=(-4.0, 0.3, 14.0), track=3, moving=False)
            bag.write_prediction(Prediction(f.stamp_ns, "camera", np.full((H // 2, W // 2), 25.0, np.float32),
                                            scale_intrinsics(K, 0.5, 0.5), [moved], T))
    out = tmp_path / "viz"
    assert main(["viz", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--out", str(out), "--video"]) == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == [f"frame_{k:06d}.png" for k in range(3)]
    assert _video_frames(out / "video.mp4") == 3
    panel = cv2.imread(str(out / "frames" / "frame_000000.png"))[..., ::-1]
    assert panel.shape[0] == 3 * (H + BAND)  # image, depth, error
    error_tile = panel[2 * (H + BAND) + BAND:, :W]
    assert tuple(error_tile[H - 2, 2]) == tuple(colorize_error(np.array([[0.25]]))[0, 0])  # 25 m vs 20 m
    assert not error_tile[2, 2].any(), "no ground truth in the sky: black"
    image_tile = panel[BAND:BAND + H, :W]
    gt_car = frames[1].objects[0]
    gt_uv = project_points(box_corners(gt_car.center, gt_car.size, gt_car.rotation_y), K)
    white = [tuple(image_tile[int(round(v)), int(round(u))]) == (255, 255, 255) for u, v in gt_uv]
    assert all(white), "ground-truth boxes in white under the predictions"
    assert "error vs gt" not in capsys.readouterr().err


def test_viz_reports_bad_inputs(tmp_path, capsys):
    _write_gt(tmp_path / "gt", _frames(2))
    assert main(["viz", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert main(["viz", str(tmp_path / "gt"), "--gt", str(tmp_path / "gt"), "--out", str(tmp_path / "o")]) == 1
    assert "holds no predictions" in capsys.readouterr().err
    assert main(["viz", str(tmp_path / "gt"), "--out", str(tmp_path / "o"), "--every", "0"]) == 2


def test_render_panel_without_camera_image_draws_on_the_depth():
    pred = Prediction(STAMP0, "camera", np.full((H, W), 10.0, np.float32), K.copy(), [_car()], None)
    panel = render_panel(None, pred)
    assert panel.shape[0] == 2 * (H + BAND)
    car = pred.objects[0]
    u, v = project_points(box_corners(car.center, car.size, car.rotation_y), K)[0]
    assert tuple(panel[BAND + int(round(v)), int(round(u))]) == CAR


def test_video_is_h264_so_browsers_play_it(tmp_path):
    from objdepth_ros.viz.video import VideoWriter

    writer = VideoWriter(tmp_path / "v.mp4", fps=5)
    for k in range(3):
        writer.write(np.full((33, 47, 3), 40 * k, np.uint8))  # odd sizes are padded to even
    writer.close()
    assert writer.frames == 3 and not list(tmp_path.glob(".*partial*"))
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode()
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.release()
    assert fourcc in ("avc1", "h264") and size == (48, 34)
    assert b"avc1" in (tmp_path / "v.mp4").read_bytes()  # the H.264 sample entry of the MP4


def test_video_without_the_encoder_says_what_to_install(tmp_path, monkeypatch):
    import builtins

    from objdepth_ros.viz import video

    real_import = builtins.__import__

    def no_ffmpeg(name, *args, **kwargs):
        if name == "imageio_ffmpeg":
            raise ImportError("No module named 'imageio_ffmpeg'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ffmpeg)
    writer = video.VideoWriter(tmp_path / "v.mp4")
    with pytest.raises(RuntimeError, match="pip install imageio-ffmpeg"):
        writer.write(np.zeros((8, 8, 3), np.uint8))
    writer.close()
    assert not (tmp_path / "v.mp4").exists()


def test_unknown_class_keeps_one_colour_in_pictures_and_markers():
    from objdepth_ros.class_colours import class_colour_unit

    assert tuple(round(c * 255) for c in class_colour_unit("Bus")) == class_colour("Bus")
