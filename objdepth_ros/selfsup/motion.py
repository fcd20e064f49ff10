"""Object motion, the static-object test and the scale loss (paper Eq. 1 and Sec. III-D).

Object motion (Eq. 1, L_t = T_t->s^-1 L_s V):  V = L_s^-1 T_t->s L_t.
V maps an object point's coordinates to the coordinates, in the object's frame at the source time, of
where that point is at the target time: the object's own motion from s to t expressed in its source
frame. V = I for a static object (then L_s L_t^-1 = T_t->s), whatever the camera does.

Static test (the paper: "we check the reprojection error of objects with camera ego-motion T against the
relative object pose change L_s L_t^-1. If the two errors are close enough, the object is then determined
as static"): e_cam / e_obj are the mean photometric errors of the object's target pixels warped with
T_t->s / with L_s L_t^-1. Static when the camera motion explains the pixels about as well as the object's
own pose change, e_cam <= ratio * e_obj + margin (1.25, 0.01 in pe units), and about as well as it
explains the static background, e_cam <= max_background_ratio * e_background (3.0). The paper's "close"
read as two-sided (also e_obj <= ratio * e_cam + margin, `two_sided`) and a cap on e_obj
(`max_object_error`) are options, off by default: measured on ObjectNet's detections with exact depth and
camera motion (experiments/static_test_check.py), a detected pose change is noisy, so a parked car's
e_obj is large (median 0.16 against e_cam 0.03) and the two-sided test rejects nearly every parked car
while passing movers (14 passed, 11 of them moving, of 93 pairs); the background rule keeps all 59
parked cars and lets 17 of 34 movers through (with 2.0: 57 and 14; parked cars on exact data reach 2.5).
Objects with fewer than `min_pixels` valid pixels are left undecided (not static). Movers that pass are the
reason for the median option of the scale target (`reduce="median"`) next to the paper's mean.

Scale loss (`scale_loss`): beta * |tran(T_t->s) - reduce_i t_i|_1 (sum over x, y, z) over the static
objects of each (sample, source) pair, averaged over the pairs that have one; exactly 0 without one.
t_i is the camera translation object i implies: the paper's tran(L_s L_t^-1) (`target="pose"`) or the
centre form c_s - R_cam c_t (`target="centre"`, the function's default, not the paper's). `reduce`
"mean" is the paper's (1/N) sum_i; "median" (the function's default) takes the per-axis median, which
a slow mover that passed the static test cannot pull. Training picks all three with `loss.scale_target`,
`loss.scale_reduce` and `loss.scale_pooling` (train.config). The object translations are detached by
default (`detach_objects`), so the metric scale flows from the detector into the camera motion and never
the other way round; `loss.scale_detach_objects: false` lets the scale loss reach ObjectNet's head too in
`full`'s joint stage, as the paper's L_final = L_photo + beta L_scale does when differentiated as written.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..geometry.camera import pixel_grid
from ..geometry.cuboid import BOX_CORNER_SIGNS, project_points
from ..geometry.se3 import invert_transform, rotation_angle
from .losses import photometric_error
from .warp import relative_object_transforms, synthesize_view

SCALE_PUSHES = ("depth", "both")  # what the object-depth scale loss moves: the depth, or depth and translation

SCALE_LOSS_WEIGHT = 0.05  # beta (paper Sec. III-D)
SCALE_REDUCES = ("mean", "median")  # how the static objects' implied translations are pooled: the paper's mean
SCALE_TARGETS = ("centre", "pose")  # the implied translation: c_s - R_cam c_t, or the paper's tran(L_s L_t^-1)


def object_motion(T: torch.Tensor, L_s: torch.Tensor, L_t: torch.Tensor) -> torch.Tensor:
    """V = L_s^-1 T_t->s L_t (..., 4, 4) (Eq. 1); broadcasts, e.g. T (B, 1, 4, 4) with L (B, N, 4, 4)."""
    return invert_transform(L_s) @ T @ L_t


def motion_magnitude(V: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Translation (m) and rotation angle (rad) of object motions V (..., 4, 4), for labelling movers."""
    return torch.linalg.vector_norm(V[..., :3, 3], dim=-1), rotation_angle(V[..., :3, :3])


@dataclass
class StaticTestConfig:
    """Thresholds of the static test: static iff the two errors are within `ratio` (+ `margin`) of each other
    and e_obj <= `max_object_error` (see the module docstring)."""

    ratio: float = 1.25
    margin: float = 0.01
    two_sided: bool = False  # also e_obj <= ratio * e_cam + margin (rejects static cars with noisy detections)
    max_object_error: float | None = None  # static needs e_obj <= this (None: no cap)
    max_background_ratio: float | None = 3.0  # static needs e_cam <= this x the background's camera-warp error
    min_pixels: int = 20
    ssim_weight: float | None = None  # alpha of the errors' pe; None: the photometric loss's (training passes
    # loss.photometric.ssim_weight), 0.85 when the test is called on its own

    @property
    def alpha(self) -> float:
        """The pe weight the test uses: `ssim_weight`, or the paper's 0.85 when it follows the loss (None)."""
        return 0.85 if self.ssim_weight is None else self.ssim_weight


@dataclass
class StaticTestResult:
    static: torch.Tensor  # (B, N) bool
    error_camera: torch.Tensor  # (B, N) mean pe of the object's pixels warped with T_t->s
    error_object: torch.Tensor  # (B, N) mean pe warped with L_s L_t^-1
    pixels: torch.Tensor  # (B, N) number of pixels both errors were averaged over
    error_background: torch.Tensor | None = None  # (B,) mean pe of the pixels no object owns, warped with T_t->s


def object_errors(
    target: torch.Tensor,
    source: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    T: torch.Tensor,
    L_t: torch.Tensor,
    L_s: torch.Tensor,
    object_valid: torch.Tensor,
    slot_map: torch.Tensor,
    ssim_weight: float = 0.85,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mean photometric error of each object's target pixels under the camera and under the object warp.

    Shapes as `warp.synthesize_view` (one source): target, source (B, 3, H, W), depth (B, 1, H, W),
    K (B, 3, 3), T (B, 4, 4), L_t, L_s (B, N, 4, 4), object_valid (B, N), slot_map (B, H, W).
    Returns (e_cam, e_obj, pixels), each (B, N), pixels counting where both warps land in the image, and
    e_background (B,): the mean camera-warp error of the pixels no object owns, the error level of what
    the camera motion explains in this sample.
    """
    B, N = L_t.shape[:2]
    cam = synthesize_view(source, depth, K, T)
    obj = synthesize_view(source, depth, K, T, L_t, L_s, object_valid, slot_map)
    pe_cam = photometric_error(cam.image, target, ssim_weight).reshape(B, -1)
    pe_obj = photometric_error(obj.image, target, ssim_weight).reshape(B, -1)
    both = (cam.valid & obj.valid).reshape(B, -1).to(pe_cam.dtype)
    index = slot_map.reshape(B, -1).long()

    def all_slots(values: torch.Tensor) -> torch.Tensor:
        return values.new_zeros(B, N + 1).scatter_add(1, index, values)

    counts, cam_sums = all_slots(both), all_slots(pe_cam * both)
    pixels = counts[:, 1:]
    denom = pixels.clamp(min=1)
    e_background = cam_sums[:, 0] / counts[:, 0].clamp(min=1)
    pixels = pixels * object_valid.to(pixels.dtype)
    return cam_sums[:, 1:] / denom, all_slots(pe_obj * both)[:, 1:] / denom, pixels, e_background


def static_test(
    target: torch.Tensor,
    source: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    T: torch.Tensor,
    L_t: torch.Tensor,
    L_s: torch.Tensor,
    object_valid: torch.Tensor,
    slot_map: torch.Tensor,
    config: StaticTestConfig | None = None,
) -> StaticTestResult:
    """Label each associated object static or not (paper Sec. III-D); arguments as `object_errors`."""
    cfg = config or StaticTestConfig()
    with torch.no_grad():
        e_cam, e_obj, pixels, e_background = object_errors(
            target, source, depth, K, T, L_t, L_s, object_valid, slot_map, cfg.alpha
        )
    static = object_valid.bool() & (pixels >= cfg.min_pixels) & static_rule(e_cam, e_obj, e_background, cfg)
    return StaticTestResult(static=static, error_camera=e_cam, error_object=e_obj, pixels=pixels,
                            error_background=e_background)


def static_rule(e_cam: torch.Tensor, e_obj: torch.Tensor, e_background: torch.Tensor,
                cfg: StaticTestConfig) -> torch.Tensor:
    """The static test's decision (B, N) from the errors (see the module docstring and StaticTestConfig)."""
    static = e_cam <= cfg.ratio * e_obj + cfg.margin
    if cfg.two_sided:
        static &= e_obj <= cfg.ratio * e_cam + cfg.margin
    if cfg.max_object_error is not None:
        static &= e_obj <= cfg.max_object_error
    if cfg.max_background_ratio is not None:
        static &= e_cam <= cfg.max_background_ratio * e_background[..., None]
    return static


def scale_loss(
    T: torch.Tensor,
    L_t: torch.Tensor,
    L_s: torch.Tensor,
    static: torch.Tensor,
    weight: float = SCALE_LOSS_WEIGHT,
    detach_objects: bool = True,
    reduce: str = "median",
    target: str = "centre",
    pooling: str = "pair",
) -> torch.Tensor:
    """beta * |tran(T_t->s) - reduce_i t_i|_1 over static objects (scalar; 0 without any), t_i per object:

    - `target` "pose" (the paper): t_i = tran(L_s^i L_t^i^-1) = c_s - R_s R_t^T c_t;
    - "centre" (default): t_i = c_s - R_cam c_t with R_cam the rotation of T (detached): where the object's
      centre says the camera went. Both are the camera translation for a static, exactly detected object;
      the centre form does not multiply a detection's orientation error by its distance (0.05 rad of
      relative yaw at 20 m adds 1 m to the paper's form), which on ObjectNet's detections halves the
      target's error (docs/training.md, "The static test and the scale target on detections").

    `reduce` "mean": (1/N) sum_i t_i, as the paper writes it; "median" (default): the per-axis median over
    the static objects (an even count takes the mean of the middle two), which one slow mover that passed
    the static test cannot pull.

    `detach_objects` (default True): no gradient reaches the object poses, so the metric scale flows from the
    detector into the camera motion only; False is the paper's loss differentiated as written (in the joint
    stage it also moves ObjectNet's head toward the predicted camera motion).

    `pooling` "pair" (the paper): one target per (sample, source) pair, the translation the pair's static
    objects imply. "batch": one metric scale factor for the whole batch, s = the `reduce` over every static
    object of the batch of its implied translation projected on the predicted one, (t_i . t) / |t|^2, and
    the loss |t - s t.detach()|_1 over every pair: it corrects the translations' common scale and nothing
    else, so a detection's noise (its implied translation is off by about as much as the camera moves in a
    frame, docs/training.md) does not pull a pair's direction or magnitude on its own.

    T (..., 4, 4), L_t and L_s (..., N, 4, 4), static (..., N) bool, with the same leading dimensions,
    e.g. (B, S) for S sources (L_t then expanded over S).
    """
    if target not in SCALE_TARGETS:
        raise ValueError(f"scale_loss target must be one of {SCALE_TARGETS}, got {target!r}")
    if reduce not in SCALE_REDUCES:
        raise ValueError(f"scale_loss reduce must be one of {SCALE_REDUCES}, got {reduce!r}")
    if pooling not in ("pair", "batch"):
        raise ValueError(f"scale_loss pooling must be 'pair' or 'batch', got {pooling!r}")
    if static.shape != L_s.shape[:-2] or L_t.shape != L_s.shape or T.shape[:-2] != L_s.shape[:-3]:
        raise ValueError(
            f"scale_loss needs T (..., 4, 4), L_t = L_s (..., N, 4, 4) and static (..., N); got T {tuple(T.shape)},"
            f" L_t {tuple(L_t.shape)}, L_s {tuple(L_s.shape)}, static {tuple(static.shape)}"
        )
    if target == "pose":
        t_obj = relative_object_transforms(L_t, L_s)[..., :3, 3]
    else:
        R = T[..., None, :3, :3].detach()
        t_obj = L_s[..., :3, 3] - (R @ L_t[..., :3, 3:])[..., 0]
    if detach_objects:
        t_obj = t_obj.detach()
    robust = reduce == "median"
    if pooling == "batch":
        return weight * batch_scale_error(T[..., :3, 3], t_obj, static, robust)
    w = static.to(t_obj.dtype)
    count = w.sum(-1)
    pooled = masked_median(t_obj, static) if robust else (t_obj * w[..., None]).sum(-2) / count.clamp(min=1)[..., None]
    err = (T[..., :3, 3] - pooled).abs().sum(-1)
    has = (count > 0).to(err.dtype)
    return weight * (err * has).sum() / has.sum().clamp(min=1)


def batch_scale_error(t: torch.Tensor, t_obj: torch.Tensor, static: torch.Tensor, robust: bool) -> torch.Tensor:
    """Mean over pairs of |t - s t.detach()|_1 with one scale s for the batch (`scale_loss` pooling "batch"):
    t (..., 3) the predicted translations, t_obj (..., N, 3) the objects' implied ones; 0 without a static
    object."""
    if not bool(static.any()):
        return (t * 0.0).sum()
    ref = t.detach()
    ratios = (t_obj * ref[..., None, :]).sum(-1) / ref.pow(2).sum(-1, keepdim=True).clamp(min=1e-12)
    ratios = ratios[static]
    s = masked_median(ratios[:, None], torch.ones_like(ratios, dtype=torch.bool))[0] if robust else ratios.mean()
    return (t - s * ref).abs().sum(-1).mean()


def _ray_entry_depth(Lp: torch.Tensor, half: torch.Tensor, rays: torch.Tensor) -> torch.Tensor:
    """Depth at which each ray (..., 3) with z = 1 enters the box of pose Lp (..., 4, 4) (camera from box)
    and half size half (..., 3); NaN where it misses or the box is behind. Slab intersection in the box
    frame; since the rays have z = 1, the ray parameter is the depth."""
    R, c = Lp[..., :3, :3], Lp[..., :3, 3]
    o = -(R.transpose(-1, -2) @ c[..., None])[..., 0]  # camera centre in the box frame
    d = (R.transpose(-1, -2) @ rays[..., None])[..., 0]
    d = torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)
    t1, t2 = (-half - o) / d, (half - o) / d
    near = torch.minimum(t1, t2).amax(-1)
    far = torch.maximum(t1, t2).amin(-1)
    return torch.where((near <= far) & (near > 0), near, torch.full_like(near, float("nan")))


def _pixel_rays(K: torch.Tensor, H: int, W: int, dtype: torch.dtype) -> torch.Tensor:
    """K^-1 [u, v, 1] (..., HW, 3) in the warp's pixel convention, for K (..., 3, 3)."""
    pix = pixel_grid(H, W, dtype, K.device).T
    return pix @ torch.linalg.inv(K.to(dtype)).transpose(-1, -2)


def cuboid_depth(L: torch.Tensor, size: torch.Tensor, K: torch.Tensor, slot_map: torch.Tensor) -> torch.Tensor:
    """Depth (B, 1, H, W) at which each pixel's ray enters the cuboid of its slot (NaN for background
    pixels and rays that miss): the visible surface a detected box predicts, for `depth_scale_factor`.

    L (B, N, 4, 4) box poses (camera from box), size (B, N, 3) l, h, w along the box's x, y, z (as
    `geometry.cuboid.box_corners`), K (B, 3, 3), slot_map (B, H, W) with 0 = background, i + 1 = slot i.
    """
    B, H, W = slot_map.shape
    rays = _pixel_rays(K, H, W, L.dtype)  # (B, HW, 3)
    slot = (slot_map.reshape(B, -1) - 1).clamp(min=0)
    Lp = L.gather(1, slot[..., None, None].expand(B, H * W, 4, 4))
    half = size.gather(1, slot[..., None].expand(B, H * W, 3)) / 2
    near = _ray_entry_depth(Lp, half, rays)
    near = torch.where(slot_map.reshape(B, -1) > 0, near, torch.full_like(near, float("nan")))
    return near.reshape(B, 1, H, W)


def render_cuboids(L: torch.Tensor, size: torch.Tensor, K: torch.Tensor, height: int,
                   width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The cuboids of one image drawn as a depth map with a z-buffer: (depth (H, W), NaN where no box;
    slot (H, W) long, i + 1 for the nearest box i a pixel's ray enters, 0 for none; where two boxes are
    equally near, the first). For the runtime's scale from object depth, where no instance masks exist: the
    nearest box stands in for the mask.

    L (N, 4, 4), size (N, 3) as `cuboid_depth`, K (3, 3) of the (height, width) image.

    Each box's rays are tested only inside the bounding rectangle of its projected corners, where they can
    meet it (the whole image for a box reaching behind the camera, whose projection is unbounded): the cost
    follows the boxes' area, not boxes x pixels (40 boxes at 640x192: about 1 s when every box tested every
    pixel, docs/node.md "A lighter ObjectNet").
    """
    depth = torch.full((height, width), float("inf"), dtype=L.dtype, device=L.device)
    slot = torch.zeros(height, width, dtype=torch.long, device=L.device)
    if L.shape[0]:
        rays = _pixel_rays(K, height, width, L.dtype).reshape(height, width, 3)
        for i, (u0, v0, u1, v1) in enumerate(_ray_windows(L, size, K.to(L.dtype), height, width)):
            if u1 <= u0 or v1 <= v0:
                continue
            near = _ray_entry_depth(L[i], size[i] / 2, rays[v0:v1, u0:u1])
            here = depth[v0:v1, u0:u1]
            closer = near < here  # False where the ray misses (NaN)
            depth[v0:v1, u0:u1] = torch.where(closer, near, here)
            slot[v0:v1, u0:u1] = torch.where(closer, torch.full_like(slot[v0:v1, u0:u1], i + 1),
                                             slot[v0:v1, u0:u1])
    return torch.where(torch.isfinite(depth), depth, torch.full_like(depth, float("nan"))), slot


def _pose_corners(L: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """Camera-frame corners (..., 8, 3) of boxes with full poses L (..., 4, 4), any rotation, and sizes
    (..., 3) l, h, w, in `BOX_CORNER_SIGNS` order."""
    signs = torch.as_tensor(BOX_CORNER_SIGNS, dtype=L.dtype, device=L.device)
    return (signs * size[..., None, :].to(L.dtype) / 2) @ L[..., :3, :3].transpose(-1, -2) + L[..., None, :3, 3]


def _ray_windows(L: torch.Tensor, size: torch.Tensor, K: torch.Tensor, height: int,
                 width: int) -> list[tuple[int, int, int, int]]:
    """Per box, the pixel rectangle (u0, v0, u1, v1), end-exclusive and clipped to the image, outside which no
    ray meets it: the bounding rectangle of its projected corners, one pixel wider on each side; the whole
    image when a corner is not in front of the camera. Corners from the full pose L, any rotation."""
    corners = _pose_corners(L, size)  # (N, 8, 3)
    uv = project_points(corners, K)
    bounded = (corners[..., 2] > 1e-6).all(-1) & torch.isfinite(uv).all(-1).all(-1)
    lo, hi = (uv.amin(1).floor() - 1).tolist(), (uv.amax(1).ceil() + 2).tolist()
    return [(max(0, int(a[0])), max(0, int(a[1])), min(width, int(b[0])), min(height, int(b[1]))) if ok
            else (0, 0, width, height) for a, b, ok in zip(lo, hi, bounded.tolist())]


def cuboids_in_view(L: torch.Tensor, size: torch.Tensor, K: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """True (...,) for each cuboid whose eight corners all lie in front of the camera and inside the
    (height, width) image (pixel centres at integers, so the image spans [-0.5, width - 0.5]): a box the image
    border does not cut. On 8 validation drives ObjectNet placed the cut boxes 6.6 % too far (median; 47 %
    for the nearest, cut on two sides) and those in view 0.3 % too near; leaving the cut ones out of the depth
    targets still made the depth worse, as DepthNet puts them farther still (docs/training.md "Boxes cut by
    the image border").

    L (..., 4, 4) box poses (camera from box), size (..., 3) l, h, w as `cuboid_depth`, K (3, 3) or one per
    leading batch index, (B, 3, 3) for L (B, N, 4, 4)."""
    corners = _pose_corners(L, size)
    K = K.to(L.dtype)
    if K.dim() == 3 and L.dim() == 4:  # one K per batch item, N boxes each
        K = K[:, None]
    uv = project_points(corners, K)
    inside = ((uv[..., 0] >= -0.5) & (uv[..., 0] <= width - 0.5) &
              (uv[..., 1] >= -0.5) & (uv[..., 1] <= height - 0.5))
    return ((corners[..., 2] > 1e-6) & inside).all(-1)


def select_slots(slot_map: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """`slot_map` (B, H, W; i + 1 = object i, 0 = none) with the pixels of the objects not in `keep` (B, N)
    bool set to 0: those objects no longer count, while the pixels they hide stay theirs, not the box behind."""
    keep = torch.cat([torch.zeros_like(keep[:, :1]), keep], 1)
    return torch.where(keep.gather(1, slot_map.flatten(1).long()).view_as(slot_map), slot_map, 0)


def depth_scale_factor(depth: torch.Tensor, box_depth: torch.Tensor, slot_map: torch.Tensor, slots: int,
                       min_pixels: int = 20) -> tuple[torch.Tensor, int]:
    """The metric scale the detected boxes give the predicted depth: the median over objects of the median
    over each object's pixels of box_depth / depth, and the number of objects it came from (>= min_pixels
    pixels where the ray meets the box). 1 (and 0 objects) when there is none. depth, box_depth (B, 1, H,
    W); slot_map (B, H, W)."""
    B = depth.shape[0]
    ratio = (box_depth / depth.detach().to(box_depth.dtype)).reshape(B, -1)
    index = slot_map.reshape(B, -1)
    values = []
    for b in range(B):
        for i in range(1, slots + 1):
            r = ratio[b][(index[b] == i) & torch.isfinite(ratio[b])]
            if r.numel() >= min_pixels:
                values.append(r.median())
    if not values:
        return torch.ones((), dtype=box_depth.dtype, device=depth.device), 0
    return torch.stack(values).median(), len(values)


def depth_scale_loss(depth: torch.Tensor, translation: torch.Tensor, k: torch.Tensor, weight: float,
                     push: str = "depth") -> torch.Tensor:
    """The scale loss of `scale_target: depth`: weight |log D - log(k D.detach())| averaged over the pixels,
    which moves every log depth by the same step toward k times itself; with push "both" also weight
    |log|t| - log(k |t|.detach())| over the translations, so depth and translation move together along the
    one direction the photometric loss cannot see (D and t scaled alike warp every pixel the same).

    depth (B, 1, H, W), translation (..., 3) PoseNet's, k the batch's factor (`depth_scale_factor`).
    Pushing the translations alone ran away (docs/training.md): k is measured on the depth, which then has
    to follow the translation through the photometric loss, and where it lags the push never stops.
    """
    if push not in SCALE_PUSHES:
        raise ValueError(f"loss.scale_push must be one of {SCALE_PUSHES}, got '{push}'")
    log_d = torch.log(depth)
    log_k = torch.log(k).to(log_d.dtype)
    loss = (log_d - log_d.detach() - log_k).abs().mean()
    if push == "both":
        log_t = torch.log(torch.linalg.vector_norm(translation, dim=-1).clamp(min=1e-9))
        loss = loss + (log_t - log_t.detach() - log_k.to(log_t.dtype)).abs().mean()
    return weight * loss


def object_depth_loss(depth: torch.Tensor, box_depth: torch.Tensor, weight: float) -> torch.Tensor:
    """weight * mean |log D - log D_box| over the pixels where D_box is finite (0 where there is none).

    depth (B, 1, H, W) predicted, box_depth (B, 1, H, W) from `cuboid_depth` (NaN off the chosen boxes): the
    detected cuboid's surface as a depth target for the pixels photometric warping cannot teach, a mover's.
    """
    on = torch.isfinite(box_depth)
    if not bool(on.any()):
        return (depth * 0.0).sum()
    log_box = torch.log(box_depth[on].clamp(min=1e-3)).to(depth.dtype)
    return weight * (torch.log(depth[on]) - log_box).abs().mean()


def masked_median(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Median over dim -2 of `values` (..., N, C) where `mask` (..., N) is True; the mean of the middle two
    for an even count; 0 where the mask is empty."""
    count = mask.sum(-1)  # (...)
    big = torch.finfo(values.dtype).max
    ordered = torch.where(mask[..., None], values, torch.full_like(values, big)).sort(-2).values
    lo = ((count - 1).clamp(min=0) // 2)[..., None, None].expand(*values.shape[:-2], 1, values.shape[-1])
    hi = (count // 2).clamp(max=values.shape[-2] - 1)[..., None, None].expand_as(lo)
    mid = 0.5 * (ordered.gather(-2, lo) + ordered.gather(-2, hi))[..., 0, :]
    return torch.where((count > 0)[..., None], mid, torch.zeros_like(mid))
