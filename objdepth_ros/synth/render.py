"""Ray casting and shading of the synthetic world (vectorised NumPy).

Rays are parameterised as X = o + t d with d = R_W_cam K^-1 [u, v, 1], so the ray parameter t of a hit
is its camera z: the depth image is t itself. The ground plane is tested for every ray; each box is
tested only on the pixel rectangle its near-clipped projection covers, which keeps the work close to
a few ray-box tests per pixel. Surface colours are functions of the surface point alone (world coordinates
for the static world, object coordinates for cars) times a Lambertian shade of the face normal under a fixed
sun: no shadows, no noise, the surface is brightness constant. A pixel shows that surface colour averaged
over its footprint on the surface (ray differentials, `pixel_footprint`; textures and patterns prefiltered
in `synth_texture`), so sub-pixel texture does not alias; with `textures.filter_px = 0` it shows the point
sample at the ray's hit. Geometry (depth, hit ids) does not depend on the texture filtering.
"""

from __future__ import annotations

import numpy as np

from .config import SynthConfig
from .scene import BUILDING, CAR, POLE, SIDEWALK, Boxes, RoadCurve
from .texture import Coord, NoiseTextures, band, disc, footprint, pick, pulses

SKY, GROUND = -2, -1  # hit ids below 0; ids >= 0 index the boxes of the frame

_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)
                   if np.sum(_SIGNS[i] != _SIGNS[j]) == 1])  # the 12 edges of a box


def project_boxes(boxes: Boxes, T_cam_W: np.ndarray, K: np.ndarray, near: float) -> np.ndarray:
    """Image extent and nearest depth (umin, umax, vmin, vmax, zmin) of each box's part in front of the near
    plane; NaN if none.

    The projection of the near-clipped (convex) box is the hull of its projected corners in front of the
    plane and of the points where its edges cross the plane; zmin bounds the depth of any of its hits.
    """
    n = len(boxes)
    if n == 0:
        return np.zeros((0, 5))
    c, s = np.cos(boxes.yaw)[:, None], np.sin(boxes.yaw)[:, None]
    loc = _SIGNS[None] * boxes.half[:, None, :]  # (n, 8, 3)
    world = np.stack([c * loc[..., 0] + s * loc[..., 2], loc[..., 1], -s * loc[..., 0] + c * loc[..., 2]], -1)
    world = world + boxes.centre[:, None, :]
    cam = world @ T_cam_W[:3, :3].T + T_cam_W[:3, 3]
    p, q = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]  # (n, 12, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = (near - p[..., 2]) / (q[..., 2] - p[..., 2])
    crossing = (p[..., 2] > near) != (q[..., 2] > near)
    cut = p + np.where(crossing, w, 0.0)[..., None] * (q - p)
    cut[..., 2] = near
    points = np.concatenate([cam, cut], axis=1)  # (n, 20, 3)
    valid = np.concatenate([cam[..., 2] > near, crossing], axis=1)
    z = np.where(valid, points[..., 2], 1.0)
    u = K[0, 0] * points[..., 0] / z + K[0, 2]
    v = K[1, 1] * points[..., 1] / z + K[1, 2]
    inf = np.inf
    out = np.stack([np.where(valid, u, inf).min(1), np.where(valid, u, -inf).max(1),
                    np.where(valid, v, inf).min(1), np.where(valid, v, -inf).max(1), np.where(valid, z, inf).min(1)], 1)
    out[~valid.any(1)] = np.nan
    return out


def grid_regions(extent: np.ndarray, width: int, height: int) -> list[tuple[int, tuple[slice, slice]]]:
    """Per box with a non-empty extent, nearest first: (box index, (rows, columns)) slices of the pixel
    centres inside it, with 1 pixel of margin, for rays laid out as an (height, width) grid."""
    ok = np.isfinite(extent).all(1)
    e = np.where(ok[:, None], extent, 0.0)
    r0 = np.clip(np.floor(e[:, 2]) - 1, 0, height).astype(int)
    r1 = np.clip(np.ceil(e[:, 3]) + 2, 0, height).astype(int)
    c0 = np.clip(np.floor(e[:, 0]) - 1, 0, width).astype(int)
    c1 = np.clip(np.ceil(e[:, 1]) + 2, 0, width).astype(int)
    keep = np.nonzero(ok & (r1 > r0) & (c1 > c0))[0]
    keep = keep[np.argsort(extent[keep, 4], kind="stable")]
    return [(int(i), (slice(r0[i], r1[i]), slice(c0[i], c1[i]))) for i in keep]


def point_regions(extent: np.ndarray, u: np.ndarray, v: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Per box, nearest first: (box index, indices of the flat rays at pixel positions (u, v) inside its
    extent + 1 px)."""
    regions = []
    ok = np.nonzero(np.isfinite(extent).all(1))[0]
    for i in ok[np.argsort(extent[ok, 4], kind="stable")]:
        u0, u1, v0, v1 = extent[i, :4]
        idx = np.nonzero((u >= u0 - 1) & (u <= u1 + 1) & (v >= v0 - 1) & (v <= v1 + 1))[0]
        if len(idx):
            regions.append((int(i), idx))
    return regions


def cast(origin: np.ndarray, d: tuple[np.ndarray, np.ndarray, np.ndarray], boxes: Boxes, regions: list,
         near: float, far: float, zmin: np.ndarray, coverage_of: np.ndarray) -> tuple[np.ndarray, ...]:
    """Nearest hit of every ray: ray parameter t (inf = none), hit id (SKY, GROUND or box index), and for the
    boxes flagged in `coverage_of` the number of rays that hit them ignoring all other geometry.

    `d` are the world ray directions as three arrays of one shape; each box is slab-tested only on the
    rays of its region (`grid_regions` slices or `point_regions` index arrays, nearest first). A box
    whose nearest depth `zmin` is not below any current hit in its region cannot win a ray and is
    skipped (unless its coverage is wanted), which culls most of the occluded far buildings.
    """
    dx, dy, dz = d
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = -origin[1] / dy
    hit_ground = (dy > 0) & (t_ground > near) & (t_ground < far)
    t_best = np.where(hit_ground, t_ground, np.inf)
    hit_id = np.where(hit_ground, GROUND, SKY).astype(np.int32)
    coverage = np.zeros(len(boxes), dtype=np.int64)
    rel = origin[None, :] - boxes.centre
    cos, sin = np.cos(boxes.yaw), np.sin(boxes.yaw)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for i, region in regions:
            if not coverage_of[i] and zmin[i] >= t_best[region].max():
                continue
            bx, by, bz = dx[region], dy[region], dz[region]
            c, s = cos[i], sin[i]
            ox, oy, oz = c * rel[i, 0] - s * rel[i, 2], rel[i, 1], s * rel[i, 0] + c * rel[i, 2]
            hx, hy, hz = boxes.half[i]
            ix = 1.0 / (c * bx - s * bz)
            iy = 1.0 / by
            iz = 1.0 / (s * bx + c * bz)
            ax, bx_ = (-hx - ox) * ix, (hx - ox) * ix
            ay, by_ = (-hy - oy) * iy, (hy - oy) * iy
            az, bz_ = (-hz - oz) * iz, (hz - oz) * iz
            t_in = np.maximum(np.maximum(np.minimum(ax, bx_), np.minimum(ay, by_)), np.minimum(az, bz_))
            t_out = np.minimum(np.minimum(np.maximum(ax, bx_), np.maximum(ay, by_)), np.maximum(az, bz_))
            hit = (t_in <= t_out) & (t_in > near) & (t_in < far)
            coverage[i] = np.count_nonzero(hit)
            sub_t = t_best[region]
            closer = hit & (t_in < sub_t)
            if isinstance(region, np.ndarray):
                target = region[closer]
                t_best[target] = t_in[closer]
                hit_id[target] = i
            else:
                sub_t[closer] = t_in[closer]
                hit_id[region][closer] = i
    return t_best, hit_id, coverage


def _layers(tex: NoiseTextures, a: Coord, b: Coord, cfg: SynthConfig, fine_scale: float = 1.0) -> np.ndarray:
    """Multi-scale luminance modulation (mean about 1) at surface coordinates (a, b) in metres.

    `fine_scale` shrinks the fine layer's texels (cars are seen from closer than facades).
    """
    tx = cfg.textures
    fp = footprint(a, b, tx.filter_px, tx.max_taps > 1)
    fine, coarse = tex.sample(a.x, b.x, (tx.fine_scale_m * fine_scale, tx.coarse_scale_m), fp, tx.max_taps)
    return (1 + tx.fine_contrast * 2 * (fine - 0.5)) * (1 + tx.coarse_contrast * 2 * (coarse - 0.5))


def _mix(a: np.ndarray, b: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """a where coverage is 1, b where 0 (exactly), linear in between; colours (N, 3), coverage (N,)."""
    w = coverage.astype(np.float32)[:, None]
    return a * w + b * (1 - w)


def sky_colour(d: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """Sky colour from the world ray direction (N, 3) alone: a horizon-to-zenith gradient."""
    elevation = np.clip(-d[:, 1] / np.linalg.norm(d, axis=1), 0.0, 1.0)
    w = np.sqrt(elevation)[:, None]
    lo, hi = np.array(cfg.lighting.sky_horizon_rgb), np.array(cfg.lighting.sky_zenith_rgb)
    return ((1 - w) * lo + w * hi).astype(np.float32)


def sun_direction(cfg: SynthConfig) -> np.ndarray:
    """Unit vector towards the sun in W (y down, so the sun has y < 0)."""
    az, el = np.deg2rad(cfg.lighting.sun_azimuth_deg), np.deg2rad(cfg.lighting.sun_elevation_deg)
    return np.array([np.sin(az) * np.cos(el), -np.sin(el), np.cos(az) * np.cos(el)])


def _ground_albedo(X: Coord, road: RoadCurve, tex: NoiseTextures, cfg: SynthConfig) -> np.ndarray:
    """Asphalt with lane markings on the carriageway, earthy verge beyond the sidewalks."""
    r, sigma = cfg.road, cfg.textures.filter_px
    z = X.x[2]
    if X.du is None:
        u = Coord(X.x[0] - road.x(z))
    else:
        slope = road.slope(z)
        u = Coord(X.x[0] - road.x(z), X.du[0] - slope * X.du[2], X.dv[0] - slope * X.dv[2])
    n = r.lanes_per_direction
    on_road = np.abs(u.x) < n * r.lane_width_m + r.parking_width_m
    albedo = np.empty((len(z), 3), dtype=np.float32)
    verge = np.nonzero(~on_road)[0]
    if len(verge):
        Xv = X[:, verge]
        lum = _layers(tex, Xv[0] * 0.6 + 311.0, Xv[2] * 0.6 + 97.0, cfg)
        albedo[verge] = np.float32([0.36, 0.42, 0.22]) * lum[:, None]
    lane = np.nonzero(on_road)[0]
    if len(lane):
        Xr, ur = X[:, lane], u[lane]
        lum = _layers(tex, Xr[0], Xr[2], cfg)
        half_w, side = r.marking_width_m / 2, abs(ur)
        paint = band(ur, -half_w, half_w, sigma)  # centre line
        edge = n * r.lane_width_m
        paint += band(side, edge - half_w, edge + half_w, sigma)  # edge lines along the parking strips
        period = r.dash_length_m + r.dash_gap_m
        dash = pulses(Xr[2] / period, 0.0, r.dash_length_m / period, sigma)
        for i in range(1, n):
            paint += band(side, i * r.lane_width_m - half_w, i * r.lane_width_m + half_w, sigma) * dash
        paint_colour = np.float32([0.85, 0.85, 0.82]) * (0.85 + 0.15 * lum[:, None])
        albedo[lane] = _mix(paint_colour, np.float32([0.33, 0.33, 0.34]) * lum[:, None], np.minimum(paint, 1.0))
    return albedo


def _sidewalk(X: Coord, axis, tint, tex, cfg):
    """Paving and kerb stones in world coordinates, so overlapping slabs give the same colour."""
    sigma = cfg.textures.filter_px
    top = axis == 1
    height = X[1] * -1.0
    lum = _layers(tex, pick(top, X[0], X[2]) + 53.0, pick(top, X[2], height * 3) + 17.0, cfg)
    joints = 1 - (1 - pulses(X[0] / 0.6, 0.0, 0.05, sigma)) * (1 - pulses(X[2] / 0.6, 0.0, 0.05, sigma))
    factor = (1.0 - 0.4 * joints * top) * np.where(top, 1.0, 1.15)  # grout lines on the paving
    return tint * (lum * factor.astype(np.float32))[:, None]


def _building(X: Coord, local: Coord, axis, half, tint, param, tex, cfg):
    """Facades with a grid of windows above the ground floor; dark roofs."""
    sigma = cfg.textures.filter_px
    vertical = axis != 1
    height = X[1] * -1.0
    a = pick(axis == 0, local[2], local[0])  # along the face
    b = pick(vertical, local[1], local[2])
    off = param[:, 0]
    lum = _layers(tex, a + off, b + off * 0.7, cfg)[:, None]
    floor_h = cfg.buildings.floor_height_m
    face_half = np.where(axis == 0, half[:, 2], half[:, 0])
    window = (vertical & (param[:, 3] > 0.5)) * band(height, floor_h, 2 * half[:, 1] - 0.6, sigma)
    window *= pulses(a / param[:, 1] + param[:, 2], 0.25, 0.75, sigma) * pulses(height / floor_h, 0.3, 0.8, sigma)
    window *= band(a, -(face_half - 0.5), face_half - 0.5, sigma)
    glass = np.float32([0.22, 0.27, 0.34]) * (0.3 + 0.7 * lum)
    roof = np.float32([0.3, 0.28, 0.27]) * lum
    return np.where(vertical[:, None], _mix(glass, tint * lum, window), roof)


def _pole(X: Coord, local: Coord, axis, tint, param, tex, cfg):
    a = pick(axis == 0, local[2], local[0])
    return tint * _layers(tex, a + param[:, 0], X[1] * -1.0 + param[:, 1], cfg)[:, None]


def _car(local: Coord, axis, sign, half, tint, param, tex, cfg):
    """Car paint in object coordinates (moves with the car): windows, wheels, lamps."""
    sigma = cfg.textures.filter_px
    l, h, w = 2 * half[:, 0], 2 * half[:, 1], 2 * half[:, 2]
    x, y, z = local[0], local[1], local[2]
    lum = _layers(tex, pick(axis == 0, z, x) + param[:, 0], pick(axis == 1, z, y) + param[:, 1], cfg, 0.5)
    lum = lum[:, None]
    top_rel = (y + h / 2) / h  # 0 at the roof, 1 at the bottom
    side, ends = axis == 2, axis == 0
    glass = (side | ends) * band(top_rel, 0.06, 0.38, sigma)
    glass *= np.where(side, band(x + 0.05 * l, -0.3 * l, 0.3 * l, sigma), band(z, -0.42 * w, 0.42 * w, sigma))
    wheel_r = 0.32
    dist2 = np.minimum(np.abs(x.x - 0.3 * l), np.abs(x.x + 0.3 * l)) ** 2 + (y.x - (h / 2 - wheel_r)) ** 2
    edge = None if x.du is None else np.sqrt(0.5 * (x.width(sigma) ** 2 + y.width(sigma) ** 2))
    wheel = side * disc(dist2, edge, wheel_r)
    lamp = ends * band(top_rel, 0.55, 0.7, sigma) * band(abs(z), 0.28 * w, 0.45 * w, sigma)
    lamp_colour = np.where((sign > 0)[:, None], np.float32([0.95, 0.92, 0.75]), np.float32([0.8, 0.1, 0.08]))
    colour = _mix(np.float32([0.22, 0.26, 0.33]) * (0.2 + 0.9 * lum), tint * lum, glass)
    colour = _mix(np.float32([0.14, 0.14, 0.14]) * (0.3 + 0.8 * lum), colour, wheel)
    return _mix(lamp_colour * (0.6 + 0.4 * lum), colour, lamp)


def pixel_footprint(t: np.ndarray, d: np.ndarray, normal: np.ndarray,
                    pixel_step: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Change (float32 (3, N) each) of the hit point X = o + t d, d (3, N), on its plane (normal (3, N) or (3,))
    per pixel along u and v, `pixel_step` being the ray direction's change per pixel (R[:, 0] / fx, R[:, 1] / fy).

    A ray moved by one pixel, d + step, meets the plane at X + t (step - (n . step) / (n . d) d).
    """
    n_d = np.einsum("i...,i...->...", normal, d) if normal.ndim == 2 else normal @ d
    n_d = np.copysign(np.maximum(np.abs(n_d), 1e-12), n_d)
    out = []
    for step in pixel_step:
        k = (normal.T @ step if normal.ndim == 2 else normal @ step) / n_d
        out.append((t * (step[:, None] - k * d)).astype(np.float32))
    return out[0], out[1]


def _box_surface(boxes: Boxes, k: np.ndarray, X: np.ndarray, sun: np.ndarray, light):
    """Local coordinates (3, N), face axis and sign, Lambertian shade and world normal of points X (3, N) on
    boxes k."""
    rel = X - np.take(boxes.centre, k, axis=0).T
    c, s = np.cos(boxes.yaw)[k], np.sin(boxes.yaw)[k]
    local = np.stack([c * rel[0] - s * rel[2], rel[1], s * rel[0] + c * rel[2]])
    half = np.take(boxes.half, k, axis=0).T
    rx, ry, rz = np.abs(local[0]) / half[0], np.abs(local[1]) / half[1], np.abs(local[2]) / half[2]
    axis = np.where((rx >= ry) & (rx >= rz), 0, np.where(ry >= rz, 1, 2))
    sign = np.sign(np.choose(axis, local))
    # world normal = R_y(yaw) applied to the local face normal; only its dot with the sun matters
    n_dot_sun = np.where(axis == 0, c * sun[0] - s * sun[2], np.where(axis == 2, s * sun[0] + c * sun[2], sun[1]))
    lam = light.ambient + light.diffuse * np.maximum(0.0, sign * n_dot_sun)
    zero = np.zeros_like(c)
    normal = np.where(axis == 0, np.stack([c, zero, -s]), np.where(axis == 2, np.stack([s, zero, c]),
                                                                   np.stack([zero, zero + 1, zero])))
    return local, axis, sign, lam.astype(np.float32), normal, (c, s)


def shade(origin: np.ndarray, d: tuple[np.ndarray, np.ndarray, np.ndarray], t: np.ndarray, hit_id: np.ndarray,
          boxes: Boxes, road: RoadCurve, tex: NoiseTextures, cfg: SynthConfig,
          pixel_step: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Linear RGB in [0, 1] (N, 3) of flat rays (three direction arrays (N,)) with hits (t, hit_id) from `cast`.

    `tex`: the drive's noise tiles. `pixel_step`: the change of the world ray direction per pixel along u and v
    (R[:, 0] / fx, R[:, 1] / fy); with it and `textures.filter_px` > 0 textures are filtered by each ray's
    footprint, without it they are point-sampled. Points are handled component-major, (3, N), one surface
    kind at a time, so gathers stay small.
    """
    rgb = np.empty((3, len(t)), dtype=np.float32)  # colour planes: 1-D scatters are fast, row scatters are not
    sun = sun_direction(cfg)
    filtered = pixel_step is not None and cfg.textures.filter_px > 0

    def put(sel, colour):
        for c in range(3):
            rgb[c][sel] = colour[:, c]
    light = cfg.lighting

    def points(sel):
        ts = t[sel]
        ds = np.stack([a[sel] for a in d])
        return ts, ds, origin[:, None] + ts * ds

    sel = np.nonzero(hit_id == SKY)[0]
    put(sel, sky_colour(np.stack([a[sel] for a in d], 1), cfg))

    sel = np.nonzero(hit_id == GROUND)[0]
    if len(sel):
        lam = light.ambient + light.diffuse * max(0.0, -sun[1])
        ts, ds, X = points(sel)
        Xc = Coord(X, *pixel_footprint(ts, ds, np.array([0.0, 1.0, 0.0]), pixel_step)) if filtered else Coord(X)
        put(sel, _ground_albedo(Xc, road, tex, cfg) * np.float32(lam))

    on_box = np.nonzero(hit_id >= 0)[0]
    box_of = hit_id[on_box]
    material = boxes.material[box_of]
    for kind in (SIDEWALK, BUILDING, POLE, CAR):
        m = np.nonzero(material == kind)[0]
        if len(m) == 0:
            continue
        sel, k = on_box[m], box_of[m]
        ts, ds, X = points(sel)
        local, axis, sign, lam, normal, (c, s) = _box_surface(boxes, k, X, sun, light)
        if filtered:
            dX = pixel_footprint(ts, ds, normal, pixel_step)
            Xc = Coord(X, *dX)
            local = Coord(local, *(np.stack([c * e[0] - s * e[2], e[1], s * e[0] + c * e[2]]) for e in dX))
        else:
            Xc, local = Coord(X), Coord(local)
        tint = np.take(boxes.tint, k, axis=0).astype(np.float32)
        param, half = np.take(boxes.param, k, axis=0), np.take(boxes.half, k, axis=0)
        if kind == SIDEWALK:
            albedo = _sidewalk(Xc, axis, tint, tex, cfg)
        elif kind == BUILDING:
            albedo = _building(Xc, local, axis, half, tint, param, tex, cfg)
        elif kind == POLE:
            albedo = _pole(Xc, local, axis, tint, param, tex, cfg)
        else:
            albedo = _car(local, axis, sign, half, tint, param, tex, cfg)
        put(sel, albedo * lam[:, None])
    return np.clip(rgb, 0.0, 1.0, out=rgb).T
