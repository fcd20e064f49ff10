"""Layout and motion of the synthetic world: road, ego camera path, static boxes, car tracks.

World frame `W`: x right, y down, z along the road's start direction, ground plane y = 0 (points
above the road have y < 0). The road's centreline is x = x_c(z), a sum of two slow sinusoids, so the
drive has gentle bends. Lateral position is `u = x - x_c(z)` (positive to the right): lanes, parking
strips, kerbs and markings are bands of u. Everything moves as a closed-form function of time, so any
frame can be produced on its own (streaming, random access for tests and a KITTI writer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.cuboid import rotation_y
from .config import SynthConfig

# Box materials (static world and cars); the renderer picks textures and patterns by these ids.
SIDEWALK, BUILDING, POLE, CAR = 1, 2, 3, 4

# Car kinds: parked cars never move; the ego-speed car keeps a fixed distance ahead of the ego.
PARKED, ONCOMING, SAME_DIRECTION, EGO_SPEED = 0, 1, 2, 3

# Independent random streams, so changing one part of the config leaves the other parts as they were.
_STREAM_ROAD, _STREAM_EGO, _STREAM_BUILDINGS, _STREAM_POLES, _STREAM_CARS, _STREAM_EGO_SPEED_CAR = range(6)


def rotation_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rotation_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _uniform(rng: np.random.Generator, lo_hi: list[float], size=None):
    return rng.uniform(lo_hi[0], lo_hi[1], size)


class RoadCurve:
    """Centreline x_c(z) = sum_i A_i sin(k_i z + phi_i) and its heading."""

    def __init__(self, amplitude: float, wavelength: list[float], rng: np.random.Generator):
        self.A = amplitude * rng.uniform(0.6, 1.0, 2) * rng.choice([-1.0, 1.0], 2)
        self.k = 2 * np.pi / _uniform(rng, wavelength, 2)
        self.phi = rng.uniform(0, 2 * np.pi, 2)

    def x(self, z):
        z = np.asarray(z, dtype=np.float64)
        return np.sum(self.A * np.sin(np.multiply.outer(z, self.k) + self.phi), axis=-1)

    def slope(self, z):
        z = np.asarray(z, dtype=np.float64)
        return np.sum(self.A * self.k * np.cos(np.multiply.outer(z, self.k) + self.phi), axis=-1)

    def heading(self, z):
        """Yaw of the road direction: the forward unit vector in W is (sin, 0, cos) of it."""
        return np.arctan(self.slope(z))


@dataclass
class Boxes:
    """Yaw-oriented boxes in W: centre (N, 3), yaw about y (N,), half extents (N, 3) along local x, y, z."""

    centre: np.ndarray
    yaw: np.ndarray
    half: np.ndarray
    material: np.ndarray  # (N,) int, SIDEWALK / BUILDING / POLE / CAR
    tint: np.ndarray  # (N, 3) float albedo
    param: np.ndarray  # (N, 4) float material parameters (texture offsets, window pitch, ...)

    def __len__(self) -> int:
        return len(self.yaw)

    def take(self, index) -> Boxes:
        return Boxes(*(a[index] for a in (self.centre, self.yaw, self.half, self.material, self.tint, self.param)))

    @staticmethod
    def concat(parts: list[Boxes]) -> Boxes:
        return Boxes(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                       ("centre", "yaw", "half", "material", "tint", "param")))


class EgoPath:
    """The camera's closed-form trajectory: road-following, slow speed changes, lane wander, jitter."""

    def __init__(self, config: SynthConfig, road: RoadCurve, rng: np.random.Generator):
        e, r = config.ego, config.road
        self.road = road
        self.v0 = e.speed_mps
        self.a = e.speed_variation
        self.w = 2 * np.pi / e.speed_period_s
        self.phase = rng.uniform(0, 2 * np.pi)
        self.lane_u = (r.lanes_per_direction - 0.5) * r.lane_width_m
        self.wander_A = e.lane_wander_m
        self.wander_k = 2 * np.pi / e.lane_wander_period_m
        self.wander_phi = rng.uniform(0, 2 * np.pi)
        self.height = config.camera.height_m
        j = e.jitter
        amps = np.deg2rad([j.pitch_deg, j.roll_deg, j.yaw_deg]).tolist() + [j.height_m]
        self.jit_amp = np.array(amps)[:, None] * np.array([0.7, 0.3])  # two sinusoids per channel
        self.jit_w = 2 * np.pi / _uniform(rng, j.period_s, (4, 2))
        self.jit_phi = rng.uniform(0, 2 * np.pi, (4, 2))

    def z(self, t):
        """Distance along z travelled at time t (speed v0 (1 + a sin(w t + phase)))."""
        t = np.asarray(t, dtype=np.float64)
        return self.v0 * t + self.v0 * self.a * (np.cos(self.phase) - np.cos(self.w * t + self.phase)) / self.w

    def _x_and_slope(self, z):
        s = self.wander_A * np.sin(self.wander_k * z + self.wander_phi)
        ds = self.wander_A * self.wander_k * np.cos(self.wander_k * z + self.wander_phi)
        return self.road.x(z) + self.lane_u + s, self.road.slope(z) + ds

    def pose(self, t: float) -> np.ndarray:
        """T_W_camera (4x4) at time t: R = R_y(heading + yaw jitter) R_x(pitch) R_z(roll)."""
        z = float(self.z(t))
        x, slope = self._x_and_slope(z)
        pitch, roll, yaw, dh = np.sum(self.jit_amp * np.sin(self.jit_w * t + self.jit_phi), axis=1)
        T = np.eye(4)
        T[:3, :3] = rotation_y(np.arctan(slope) + yaw) @ rotation_x(pitch) @ rotation_z(roll)
        T[:3, 3] = [x, -(self.height + dh), z]
        return T


@dataclass
class CarTracks:
    """All cars of a drive; position along the road is z(t) = z0 + v t + follow (z_ego(t) - z_ego(0))."""

    track_id: np.ndarray  # (N,) int, 1..
    kind: np.ndarray  # (N,) PARKED / ONCOMING / SAME_DIRECTION / EGO_SPEED
    u: np.ndarray  # (N,) lateral offset from the centreline
    z0: np.ndarray
    v: np.ndarray  # signed speed along z
    follow: np.ndarray  # (N,) 1.0 for the ego-speed car
    backwards: np.ndarray  # (N,) bool: faces -z (oncoming lanes, left parking strip)
    size: np.ndarray  # (N, 3) l, h, w
    tint: np.ndarray  # (N, 3)
    param: np.ndarray  # (N, 4) texture offsets

    def __len__(self) -> int:
        return len(self.track_id)

    def z(self, t: float, ego: EgoPath) -> np.ndarray:
        return self.z0 + self.v * t + self.follow * (ego.z(t) - ego.z(0.0))

    def boxes(self, t: float, ego: EgoPath, road: RoadCurve, index=None) -> Boxes:
        """The cars at time t as boxes in W, KITTI axes: local x = length (car forward), y down, z width."""
        sel = slice(None) if index is None else index
        z = self.z(t, ego)[sel]
        size = self.size[sel]
        centre = np.stack([road.x(z) + self.u[sel], -size[:, 1] / 2, z], axis=1)
        # KITTI: the length axis (object x) points along the car's heading; R_y(a) x = (cos a, 0, -sin a),
        # and the road direction is (sin psi, 0, cos psi), so a = psi - pi/2 (and + pi/2 facing -z).
        yaw = road.heading(z) + np.where(self.backwards[sel], np.pi / 2, -np.pi / 2)
        n = len(z)
        return Boxes(centre, yaw, size / 2, np.full(n, CAR), self.tint[sel], self.param[sel])


def _car_sizes(rng: np.random.Generator, config: SynthConfig, n: int) -> np.ndarray:
    """(n, 3) l, h, w: cars, and with `large_vehicle_probability` vans and trucks (`vehicle_class` tells)."""
    c = config.cars
    sizes = np.stack([_uniform(rng, c.length_m, n), _uniform(rng, c.height_m, n), _uniform(rng, c.width_m, n)], 1)
    if c.large_vehicle_probability > 0:  # extra draws only then: the default world's bytes stay as they were
        kind = rng.uniform(size=n)
        for j in np.flatnonzero(kind < c.large_vehicle_probability):
            ranges = ((c.van_length_m, c.van_height_m, c.van_width_m) if kind[j] < c.large_vehicle_probability / 2
                      else (c.truck_length_m, c.truck_height_m, c.truck_width_m))
            sizes[j] = [_uniform(rng, r) for r in ranges]
    return sizes


def vehicle_class(size: np.ndarray) -> str:
    """KITTI class of a synthetic vehicle from its (l, h, w): Truck above 6 m, Van above 1.85 m high, else Car.

    The size ranges of the three kinds do not overlap in these two measures (synth config defaults)."""
    length, height = float(size[0]), float(size[1])
    return "Truck" if length > 6.0 else "Van" if height > 1.85 else "Car"


_CAR_PALETTE = np.array([
    [0.75, 0.08, 0.07], [0.12, 0.2, 0.55], [0.82, 0.82, 0.8], [0.22, 0.22, 0.24], [0.45, 0.47, 0.5],
    [0.15, 0.4, 0.2], [0.85, 0.6, 0.1], [0.55, 0.35, 0.2], [0.35, 0.15, 0.45], [0.6, 0.75, 0.85],
])


def _lane_queue(rng, config, z_lo, z_hi, mean_gap, empty_probability=0.0):
    """Car sizes and centres z along one lane from z_lo to z_hi, with random gaps (bumper to bumper)."""
    zs, sizes = [], []
    z = z_lo + rng.exponential(mean_gap)
    while z < z_hi:
        size = _car_sizes(rng, config, 1)[0]
        if rng.uniform() >= empty_probability:
            zs.append(z + size[0] / 2)
            sizes.append(size)
        z += size[0] + config.cars.min_gap_m + rng.exponential(mean_gap)
    return np.array(zs, dtype=np.float64), np.array(sizes, dtype=np.float64).reshape(-1, 3)


def make_cars(config: SynthConfig, ego: EgoPath, rng: np.random.Generator, rng_ego_speed: np.random.Generator
              ) -> CarTracks:
    """Parked cars in both parking strips, traffic in every lane but the ego's, maybe one ego-speed car.

    Cars in one lane share a lane speed plus a small spread sorted so that leaders are faster: gaps never
    shrink, so cars never overlap. Each lane is filled over the stretch of road its cars can be seen on.
    """
    c, r = config.cars, config.road
    T = (config.frames - 1) / config.rate_hz
    z_ego0, z_ego1 = float(ego.z(0.0)), float(ego.z(T))
    view = config.camera.far_m
    n_lanes = r.lanes_per_direction
    half_road = n_lanes * r.lane_width_m + r.parking_width_m
    groups = []  # (kind, u array, z0, v, follow, backwards, sizes)

    for side in (1.0, -1.0):
        zs, sizes = _lane_queue(rng, config, z_ego0 - 60, z_ego1 + view, c.parked_mean_gap_m,
                                c.parked_empty_probability)
        # kerb-side edge 0.15-0.45 m from the kerb (the kerb follows the bends only piecewise)
        u = side * (half_road - 0.15 - sizes[:, 2] / 2 - rng.uniform(0, 0.3, len(zs)))
        groups.append((PARKED, u, zs, np.zeros(len(zs)), 0.0, side < 0, sizes))

    lanes = [(-1.0, i) for i in range(n_lanes)] + [(1.0, i) for i in range(n_lanes - 1)]
    for direction, i in lanes:
        oncoming = direction < 0
        speed_range = c.oncoming_speed_mps if oncoming else c.same_direction_speed_mps
        lane_v = _uniform(rng, speed_range)
        v_signed = direction * lane_v
        rel = v_signed - ego.v0  # lane speed relative to the ego, along z
        lo = z_ego0 - 60 - max(0.0, rel * T)
        hi = z_ego1 + view - min(0.0, (v_signed * T))
        mean_gap = c.oncoming_mean_gap_m if oncoming else c.same_direction_mean_gap_m
        zs, sizes = _lane_queue(rng, config, lo, hi, mean_gap)
        spread = np.sort(rng.uniform(-c.speed_spread_mps, c.speed_spread_mps, len(zs)))
        order = np.argsort(zs * direction)  # rank along the direction of travel: leaders get the fastest
        v = np.empty(len(zs))
        v[order] = direction * np.maximum(lane_v + spread, 0.5)
        u = direction * (i + 0.5) * r.lane_width_m + rng.uniform(-c.lateral_jitter_m, c.lateral_jitter_m, len(zs))
        groups.append((ONCOMING if oncoming else SAME_DIRECTION, u, zs, v, 0.0, oncoming, sizes))

    if rng_ego_speed.uniform() < c.ego_speed_probability:  # own stream: the same drives have it whatever else changes
        size = _car_sizes(rng_ego_speed, config, 1)
        distance = _uniform(rng_ego_speed, c.ego_speed_distance_m) + size[0, 0] / 2
        groups.append((EGO_SPEED, np.array([ego.lane_u]), np.array([z_ego0 + distance]), np.zeros(1), 1.0, False,
                       size))

    parts = {k: [] for k in ("kind", "u", "z0", "v", "follow", "backwards", "size")}
    for kind, u, zs, v, follow, backwards, sizes in groups:
        n = len(zs)
        parts["kind"].append(np.full(n, kind))
        parts["u"].append(u)
        parts["z0"].append(zs)
        parts["v"].append(v)
        parts["follow"].append(np.full(n, follow))
        parts["backwards"].append(np.full(n, backwards))
        parts["size"].append(sizes)
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    n = len(arrays["kind"])
    if n > 65535:
        raise ValueError(f"synthetic world: {n} cars do not fit uint16 instance ids; shorten the drive")
    tint = _CAR_PALETTE[rng.integers(0, len(_CAR_PALETTE), n)] * rng.uniform(0.85, 1.1, (n, 1))
    param = rng.uniform(0, 1000, (n, 4))
    return CarTracks(np.arange(1, n + 1), follow=arrays["follow"], tint=np.clip(tint, 0, 1), param=param,
                     **{k: arrays[k] for k in ("kind", "u", "z0", "v", "backwards", "size")})


def _along_road(road: RoadCurve, z: np.ndarray, u_inner: np.ndarray, depth: np.ndarray):
    """Centres and yaws of road-aligned boxes whose inner (road-facing) edge is at lateral u_inner.

    With yaw = road heading psi the box's local z axis runs along the road and its local x axis points
    to the right of the road (R_y(psi) maps x to (cos psi, 0, -sin psi)); `depth` is the local-x extent.
    """
    psi = road.heading(z)
    side = np.sign(u_inner)
    normal_x, normal_z = np.cos(psi), -np.sin(psi)  # horizontal unit normal pointing to +u (right)
    x0 = road.x(z) + u_inner
    cx = x0 + side * depth / 2 * normal_x
    cz = z + side * depth / 2 * normal_z
    return cx, cz, psi


def make_static(config: SynthConfig, road: RoadCurve, z_lo: float, z_hi: float, seed: int) -> Boxes:
    """Sidewalk slabs, buildings and poles on both sides of the road between z_lo and z_hi."""
    r, b, p = config.road, config.buildings, config.poles
    half_road = r.lanes_per_direction * r.lane_width_m + r.parking_width_m
    parts = []

    # Sidewalk slabs: consecutive slabs overlap a little so no gap opens on the outside of a bend.
    L = r.sidewalk_slab_m
    zc = np.arange(z_lo - L, z_hi + L, L) + L / 2
    overlap = 0.5 + r.sidewalk_width_m * 0.1
    for side in (1.0, -1.0):
        cx, cz, psi = _along_road(road, zc, np.full(len(zc), side * half_road), np.full(len(zc), r.sidewalk_width_m))
        n = len(zc)
        centre = np.stack([cx, np.full(n, -r.kerb_height_m / 2), cz], 1)
        half = np.tile([r.sidewalk_width_m / 2, r.kerb_height_m / 2, L / 2 + overlap], (n, 1))
        parts.append(Boxes(centre, psi, half, np.full(n, SIDEWALK), np.tile([0.62, 0.6, 0.57], (n, 1)),
                           np.zeros((n, 4))))

    rng = np.random.default_rng([seed, _STREAM_BUILDINGS])
    facade_palette = np.array([[0.75, 0.65, 0.5], [0.6, 0.35, 0.28], [0.8, 0.78, 0.72], [0.5, 0.52, 0.55],
                               [0.7, 0.55, 0.4], [0.85, 0.8, 0.6], [0.45, 0.4, 0.38]])
    for side in (1.0, -1.0):
        zs, widths = [], []
        z = z_lo - 40
        while z < z_hi + 40:
            w = _uniform(rng, b.width_m)
            zs.append(z + w / 2)
            widths.append(w)
            z += w + _uniform(rng, b.gap_m)
        zs, widths = np.array(zs), np.array(widths)
        n = len(zs)
        depth = _uniform(rng, b.depth_m, n)
        height = _uniform(rng, b.height_m, n)
        setback = _uniform(rng, b.setback_m, n)
        u_inner = side * (half_road + r.sidewalk_width_m + setback)
        cx, cz, psi = _along_road(road, zs, u_inner, depth)
        centre = np.stack([cx, -height / 2, cz], 1)
        half = np.stack([depth / 2, height / 2, widths / 2], 1)
        tint = facade_palette[rng.integers(0, len(facade_palette), n)] * rng.uniform(0.85, 1.1, (n, 1))
        # param: texture offset, window column pitch, window phase, has-windows flag
        param = np.stack([rng.uniform(0, 1000, n), _uniform(rng, b.window_spacing_m, n), rng.uniform(0, 1, n),
                          (rng.uniform(size=n) < 0.85).astype(float)], 1)
        parts.append(Boxes(centre, psi, half, np.full(n, BUILDING), np.clip(tint, 0, 1), param))

    rng = np.random.default_rng([seed, _STREAM_POLES])
    for side in (1.0, -1.0):
        zs = []
        z = z_lo - 20 + rng.uniform(0, p.spacing_m[1])
        while z < z_hi + 20:
            zs.append(z)
            z += _uniform(rng, p.spacing_m)
        zs = np.array(zs)
        n = len(zs)
        height = _uniform(rng, p.height_m, n)
        cx, cz, psi = _along_road(road, zs, np.full(n, side * (half_road + p.kerb_offset_m)),
                                  np.full(n, p.thickness_m))
        centre = np.stack([cx, -r.kerb_height_m - height / 2, cz], 1)
        half = np.stack([np.full(n, p.thickness_m / 2), height / 2, np.full(n, p.thickness_m / 2)], 1)
        parts.append(Boxes(centre, psi, half, np.full(n, POLE), np.tile([0.42, 0.43, 0.45], (n, 1)),
                           rng.uniform(0, 1000, (n, 4))))
    return Boxes.concat(parts)


class Scene:
    """Everything of one drive except the pixels: road, ego path, static boxes (sorted by z), cars."""

    def __init__(self, config: SynthConfig, seed: int):
        self.config = config
        self.seed = int(seed)
        self.road = RoadCurve(config.road.turn_amplitude_m, config.road.turn_wavelength_m,
                              np.random.default_rng([self.seed, _STREAM_ROAD]))
        self.ego = EgoPath(config, self.road, np.random.default_rng([self.seed, _STREAM_EGO]))
        T = (config.frames - 1) / config.rate_hz
        z_lo, z_hi = float(self.ego.z(0.0)) - 60, float(self.ego.z(T)) + config.camera.far_m
        static = make_static(config, self.road, z_lo, z_hi, self.seed)
        self.static = static.take(np.argsort(static.centre[:, 2], kind="stable"))
        self._static_reach = float(np.max(np.linalg.norm(self.static.half, axis=1)))
        self.cars = make_cars(config, self.ego, np.random.default_rng([self.seed, _STREAM_CARS]),
                              np.random.default_rng([self.seed, _STREAM_EGO_SPEED_CAR]))
        self.half_road = config.road.lanes_per_direction * config.road.lane_width_m + config.road.parking_width_m

    def time(self, k: int) -> float:
        return k / self.config.rate_hz

    def static_near(self, z_cam: float, behind: float = 30.0) -> Boxes:
        """Static boxes whose z-extent overlaps [z_cam - behind, z_cam + far]."""
        z = self.static.centre[:, 2]
        lo = np.searchsorted(z, z_cam - behind - self._static_reach)
        hi = np.searchsorted(z, z_cam + self.config.camera.far_m + self._static_reach)
        return self.static.take(slice(lo, hi))

    def cars_near(self, t: float, z_cam: float, behind: float = 30.0) -> tuple[np.ndarray, Boxes]:
        """Indices into `cars` and their boxes at time t, for cars within [z_cam - behind, z_cam + far]."""
        z = self.cars.z(t, self.ego)
        idx = np.nonzero((z > z_cam - behind) & (z < z_cam + self.config.camera.far_m))[0]
        return idx, self.cars.boxes(t, self.ego, self.road, idx)
