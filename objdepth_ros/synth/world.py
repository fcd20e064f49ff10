"""The synthetic driving world: procedural KITTI-like drives with exact ground truth.

`generate_drive(config, seed)` streams `Frame`s (RGB, depth, instances, 3D boxes, camera pose) rendered by
ray casting the scene of `synth_scene` with `synth_render` (textures anti-aliased by `synth_texture`).
`SynthWorld` gives random access to any frame and to the per-frame internals (exact camera and object poses,
arbitrary rays) that tests and a KITTI-format writer reuse. Same config and seed give the same bytes,
whether frames are rendered in this process or in `synth_parallel`'s worker processes.

Frames: `odom` is the camera optical frame of frame 0 (T_odom_camera of frame 0 is the identity). Pixel
centres are at integer (u, v); K is KITTI's P_rect_02 scaled to the output size. Cars are listed when at
least `objects.min_visible_pixels` of their pixels are visible (a visible pixel is in front of the
camera by construction); a car beside the camera may then have its centre at z <= 0.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from ..geometry.camera import scale_intrinsics
from ..geometry.se3 import invert_transform
from ..records import Frame, ObjectBox
from .config import SynthConfig, config_from_dict, load_config
from .parallel import render_in_workers
from .render import GROUND, SKY, cast, grid_regions, point_regions, project_boxes, shade
from .scene import PARKED, Boxes, Scene, vehicle_class
from .texture import NoiseTextures

__all__ = ["GROUND", "KITTI_K", "SKY", "KITTI_SIZE", "FrameTruth", "SynthConfig", "SynthWorld", "config_from_dict",
           "generate_drive", "load_config", "synth_intrinsics"]

KITTI_SIZE = (1242, 375)  # (width, height) of KITTI's rectified camera 2 images
KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])  # P_rect_02[:, :3]


def synth_intrinsics(width: int, height: int) -> np.ndarray:
    """KITTI P_rect_02 intrinsics scaled to (width, height): fx, cx by width/1242, fy, cy by height/375."""
    return scale_intrinsics(KITTI_K, width / KITTI_SIZE[0], height / KITTI_SIZE[1])


@dataclass
class FrameTruth:
    """Internals of one frame: exact poses in the world frame W (x right, y down, ground y = 0)."""

    index: int
    time_s: float
    stamp_ns: int
    T_world_camera: np.ndarray  # (4, 4)
    T_odom_camera: np.ndarray  # (4, 4), odom = camera frame 0
    track_ids: np.ndarray  # (N,) cars near the camera (listed or not)
    T_world_objects: np.ndarray  # (N, 4, 4) exact object-to-world poses, KITTI object axes, geometric centre
    sizes: np.ndarray  # (N, 3) l, h, w
    moving: np.ndarray  # (N,) bool

    @property
    def T_camera_objects(self) -> np.ndarray:
        """(N, 4, 4) exact object-to-camera poses (with camera pitch/roll, unlike ObjectBox.pose())."""
        return invert_transform(self.T_world_camera)[None] @ self.T_world_objects


class SynthWorld:
    """One drive: scene, camera and renderer; `render(k)` makes frame k independently of the others."""

    def __init__(self, config: SynthConfig, seed: int):
        config.validate()
        self.config = config
        self.seed = int(seed)
        self.scene = Scene(config, self.seed)
        cam = config.camera
        self.width, self.height = cam.width, cam.height
        self.K = synth_intrinsics(cam.width, cam.height)
        tex_seed = self.seed if config.textures.seed is None else config.textures.seed
        self.textures = NoiseTextures(tex_seed, config.textures.tile_size, config.textures.filter_px > 0)
        self._u = (np.arange(self.width, dtype=np.float64) - self.K[0, 2]) / self.K[0, 0]
        self._v = (np.arange(self.height, dtype=np.float64) - self.K[1, 2]) / self.K[1, 1]
        self._T_odom_world = invert_transform(self.camera_pose_world(0))

    def __len__(self) -> int:
        return self.config.frames

    def stamp_ns(self, k: int) -> int:
        return self.config.start_stamp_ns + int(round(k * 1e9 / self.config.rate_hz))

    def camera_pose_world(self, k: int) -> np.ndarray:
        """T_W_camera of frame k."""
        return self.scene.ego.pose(self.scene.time(k))

    def odom_pose(self, k: int) -> np.ndarray:
        """T_odom_camera of frame k (odom = the camera frame of frame 0)."""
        return self._T_odom_world @ self.camera_pose_world(k)

    def _geometry(self, k: int):
        t = self.scene.time(k)
        T_wc = self.camera_pose_world(k)
        static = self.scene.static_near(T_wc[2, 3])
        car_idx, cars = self.scene.cars_near(t, T_wc[2, 3])
        return T_wc, Boxes.concat([static, cars]), len(static), car_idx

    def truth(self, k: int) -> FrameTruth:
        """Exact camera and object poses of frame k, for every car near the camera."""
        T_wc, boxes, n_static, car_idx = self._geometry(k)
        cars = boxes.take(slice(n_static, None))
        T = np.tile(np.eye(4), (len(cars), 1, 1))
        c, s = np.cos(cars.yaw), np.sin(cars.yaw)
        T[:, 0, 0], T[:, 0, 2], T[:, 2, 0], T[:, 2, 2] = c, s, -s, c
        T[:, :3, 3] = cars.centre
        tracks = self.scene.cars
        return FrameTruth(k, self.scene.time(k), self.stamp_ns(k), T_wc, self._T_odom_world @ T_wc,
                          tracks.track_id[car_idx], T, tracks.size[car_idx], tracks.kind[car_idx] != PARKED)

    def _dirs(self, R: np.ndarray, du: np.ndarray, dv: np.ndarray):
        return tuple(R[i, 0] * du + R[i, 1] * dv + R[i, 2] for i in range(3))

    def cast(self, k: int, u: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
        """Render arbitrary (sub-)pixel positions of frame k: float64 depth (NaN sky), instance ids, RGB in [0, 1].

        Used to check correspondences exactly; `render` is the same computation on the pixel grid.
        """
        u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
        shape = u.shape
        u, v = u.reshape(-1), v.reshape(-1)
        T_wc, boxes, n_static, car_idx = self._geometry(k)
        d = self._dirs(T_wc[:3, :3], (u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1])
        cam = self.config.camera
        extent = project_boxes(boxes, invert_transform(T_wc), self.K, cam.near_m)
        t, hit, _ = cast(T_wc[:3, 3], d, boxes, point_regions(extent, u, v), cam.near_m, cam.far_m, extent[:, 4],
                         np.zeros(len(boxes), bool))
        return self._outputs(T_wc, d, t, hit, boxes, n_static, car_idx, shape)

    def _outputs(self, T_wc, d, t, hit, boxes, n_static, car_idx, shape):
        d_flat = tuple(a.reshape(-1) for a in d)
        step = (T_wc[:3, 0] / self.K[0, 0], T_wc[:3, 1] / self.K[1, 1])  # ray change per pixel: footprints
        rgb = shade(T_wc[:3, 3], d_flat, t.reshape(-1), hit.reshape(-1), boxes, self.scene.road, self.textures,
                    self.config, step)
        depth = np.where(np.isfinite(t), t, np.nan)
        ids = np.zeros(n_static + len(car_idx) + 2, dtype=np.uint16)  # lookup by hit id + 2
        ids[2 + n_static:] = self.scene.cars.track_id[car_idx]
        instance = ids[hit + 2]
        return {"depth": depth.reshape(shape), "instance": instance.reshape(shape), "rgb": rgb.reshape(*shape, 3),
                "hit": hit.reshape(shape)}

    def render(self, k: int) -> Frame:
        """Frame k with image, depth, instances, listed objects and T_odom_camera."""
        if not 0 <= k < self.config.frames:
            raise IndexError(f"frame {k} outside the drive of {self.config.frames} frames")
        cam, W, H = self.config.camera, self.width, self.height
        T_wc, boxes, n_static, car_idx = self._geometry(k)
        T_cw = invert_transform(T_wc)
        d = self._dirs(T_wc[:3, :3], self._u[None, :], self._v[:, None])
        extent = project_boxes(boxes, T_cw, self.K, cam.near_m)
        is_car = np.arange(len(boxes)) >= n_static
        t, hit, coverage = cast(T_wc[:3, 3], d, boxes, grid_regions(extent, W, H), cam.near_m, cam.far_m,
                                extent[:, 4], is_car)
        out = self._outputs(T_wc, d, t, hit, boxes, n_static, car_idx, (H, W))
        image = (out["rgb"] * 255.0 + 0.5).astype(np.uint8)
        visible = np.bincount(hit.reshape(-1) + 2, minlength=len(boxes) + 2)[2 + n_static:]
        objects = self._objects(T_cw, boxes.take(slice(n_static, None)), car_idx, extent[n_static:], visible,
                                coverage[n_static:])
        return Frame(stamp_ns=self.stamp_ns(k), frame_id=self.config.frame_id, image=image, K=self.K.copy(),
                     depth=out["depth"].astype(np.float32), instances=out["instance"], objects=objects,
                     T_odom_camera=self._T_odom_world @ T_wc)

    def _objects(self, T_cw, cars: Boxes, car_idx, extent, visible, coverage) -> list[ObjectBox]:
        """ObjectBoxes of the listed cars, ordered by track id."""
        W, H = self.width, self.height
        tracks = self.scene.cars
        lo, hi = self.config.objects.occlusion_thresholds
        objects = []
        for j in np.argsort(tracks.track_id[car_idx], kind="stable"):
            if visible[j] < max(1, self.config.objects.min_visible_pixels):
                continue
            i = car_idx[j]
            centre = T_cw[:3, :3] @ cars.centre[j] + T_cw[:3, 3]
            c, s = np.cos(cars.yaw[j]), np.sin(cars.yaw[j])
            R = T_cw[:3, :3] @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
            ry = float(np.arctan2(-R[2, 0], R[0, 0]))  # yaw of the length axis seen in the camera's x-z plane
            u0, u1, v0, v1 = extent[j, :4]
            box2d = np.array([np.clip(u0, 0, W - 1), np.clip(v0, 0, H - 1), np.clip(u1, 0, W - 1),
                              np.clip(v1, 0, H - 1)])
            full = (u1 - u0) * (v1 - v0)
            inside = (box2d[2] - box2d[0]) * (box2d[3] - box2d[1])
            truncation = float(np.clip(1.0 - inside / full, 0.0, 1.0)) if full > 0 else 1.0
            hidden = 1.0 - visible[j] / max(coverage[j], 1)
            occlusion = 0 if hidden < lo else (1 if hidden < hi else 2)
            objects.append(ObjectBox(class_name=vehicle_class(tracks.size[i]), track_id=int(tracks.track_id[i]),
                                     center=centre,
                                     size=tracks.size[i].copy(), rotation_y=ry, box2d=box2d,
                                     truncation=truncation, occlusion=occlusion,
                                     moving=bool(tracks.kind[i] != PARKED)))
        return objects


def generate_drive(config: SynthConfig, seed: int, workers: int = 1) -> Iterator[Frame]:
    """Stream the frames of one drive in order; only the current frame (and, with `workers` > 1 render
    processes, a few rendered ahead) is held in memory. The frames do not depend on `workers`."""
    world = SynthWorld(config, seed)
    if workers > 1:
        yield from render_in_workers(world, workers)
        return
    for k in range(config.frames):
        yield world.render(k)
