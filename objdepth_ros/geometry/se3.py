"""Rigid transforms SE(3): rotations (axis-angle, quaternion, matrix) and 4x4 homogeneous transforms.

All functions are batched over leading dimensions and accept NumPy arrays or torch tensors, returning the
same kind. The computations are written once in torch (NumPy inputs run through float64 tensors), so the
training losses get gradients and the data layer gets the same numbers. Conversions are stable at zero
rotation and at pi, including their gradients (Taylor series where a closed form divides by ~0).

Quaternions are (x, y, z, w), the order of ROS `geometry_msgs/Quaternion`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

Array = np.ndarray | torch.Tensor

_SMALL_ANGLE2 = 1e-6  # theta^2 below which the Taylor series (error < theta^6 ~ 1e-18) replaces sin/theta


def _torch_api(fn: Callable[..., torch.Tensor]) -> Callable[..., Array]:
    """Run a torch implementation on NumPy inputs too (as float64), returning the input's kind."""

    def wrapper(*args: Array, **kwargs) -> Array:
        if any(isinstance(a, torch.Tensor) for a in args):
            return fn(*(torch.as_tensor(a) if not isinstance(a, torch.Tensor) else a for a in args), **kwargs)
        out = fn(*(torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in args), **kwargs)
        return out.numpy()

    wrapper.__name__ = fn.__name__
    wrapper.__qualname__ = fn.__qualname__
    wrapper.__doc__ = fn.__doc__
    return wrapper


def _check_last(x: torch.Tensor, shape: tuple[int, ...], name: str) -> None:
    if tuple(x.shape[x.dim() - len(shape) :]) != shape:
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, shape))}), got {tuple(x.shape)}")


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix [v]x (..., 3, 3) of vectors v (..., 3): [v]x w = v x w."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    rows = [torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1), torch.stack([-y, x, zero], -1)]
    return torch.stack(rows, -2)


@_torch_api
def axis_angle_to_matrix(axis_angle: Array) -> Array:
    """Rotation matrices (..., 3, 3) from axis-angle vectors (..., 3) (Rodrigues; angle = vector norm)."""
    _check_last(axis_angle, (3,), "axis_angle")
    theta2 = (axis_angle * axis_angle).sum(-1)
    small = theta2 < _SMALL_ANGLE2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))  # safe: no sqrt(0) gradient
    a = torch.where(small, 1 - theta2 / 6 + theta2**2 / 120, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - torch.cos(theta)) / theta**2)
    K = skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device).expand(K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


@_torch_api
def quaternion_to_matrix(quaternion: Array) -> Array:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) in (x, y, z, w) order; normalised first."""
    _check_last(quaternion, (4,), "quaternion")
    norm = torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)
    if bool((norm < 1e-12).any()):
        raise ValueError("quaternion has zero norm; a rotation quaternion needs |q| > 0 (identity is (0, 0, 0, 1))")
    x, y, z, w = (quaternion / norm).unbind(-1)
    rows = [
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ]
    return torch.stack(rows, -2)


@_torch_api
def matrix_to_quaternion(R: Array) -> Array:
    """Unit quaternions (..., 4), (x, y, z, w) with w >= 0, from rotation matrices (..., 3, 3).

    Computes the four candidate forms (one per largest component) and keeps the best conditioned one,
    so the result is accurate for every rotation, including angles near pi.
    """
    _check_last(R, (3, 3), "R")
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # 4 q_k^2 for k = w, x, y, z; clamped so that the sqrt gradient stays finite.
    four_sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    root = torch.sqrt(four_sq.clamp(min=1e-12))  # 2 |q_k|
    d21, d02, d10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s01, s02, s12 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    # Candidate k, in (x, y, z, w) order, each equal to 4 q_k * q (up to sign).
    cands = torch.stack(
        [
            torch.stack([d21, d02, d10, root[..., 0] ** 2], -1),
            torch.stack([root[..., 1] ** 2, s01, s02, d21], -1),
            torch.stack([s01, root[..., 2] ** 2, s12, d02], -1),
            torch.stack([s02, s12, root[..., 3] ** 2, d10], -1),
        ],
        -2,
    ) / (2 * root[..., :, None])
    best = four_sq.argmax(-1)
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., 3:] < 0, -q, q)


@_torch_api
def quaternion_to_axis_angle(quaternion: Array) -> Array:
    """Axis-angle vectors (..., 3), angle in [0, pi], from quaternions (..., 4) in (x, y, z, w) order."""
    _check_last(quaternion, (4,), "quaternion")
    q = quaternion / torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)
    q = torch.where(q[..., 3:] < 0, -q, q)
    v, w = q[..., :3], q[..., 3]
    n2 = (v * v).sum(-1)
    small = n2 < _SMALL_ANGLE2
    n = torch.sqrt(torch.where(small, torch.ones_like(n2), n2))
    # angle / |v| = 2 atan2(|v|, w) / |v|; for small |v| (then w ~ 1): 2/w (1 - |v|^2 / (3 w^2)).
    factor = torch.where(small, 2 / w * (1 - n2 / (3 * w * w)), 2 * torch.atan2(n, w) / n)
    return v * factor[..., None]


@_torch_api
def matrix_to_axis_angle(R: Array) -> Array:
    """Axis-angle vectors (..., 3), angle in [0, pi], from rotation matrices (..., 3, 3)."""
    return quaternion_to_axis_angle(matrix_to_quaternion(R))


@_torch_api
def axis_angle_to_quaternion(axis_angle: Array) -> Array:
    """Unit quaternions (..., 4) in (x, y, z, w) order from axis-angle vectors (..., 3)."""
    _check_last(axis_angle, (3,), "axis_angle")
    theta2 = (axis_angle * axis_angle).sum(-1)
    small = theta2 < _SMALL_ANGLE2
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    half_sinc = torch.where(small, 0.5 - theta2 / 48, torch.sin(theta / 2) / theta)
    w = torch.where(small, 1 - theta2 / 8, torch.cos(theta / 2))
    return torch.cat([axis_angle * half_sinc[..., None], w[..., None]], -1)


@_torch_api
def make_transform(R: Array, t: Array) -> Array:
    """Homogeneous transforms (..., 4, 4) = [R | t; 0 0 0 1] from rotations (..., 3, 3) and translations (..., 3)."""
    _check_last(R, (3, 3), "R")
    _check_last(t, (3,), "t")
    lead = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    top = torch.cat([R.expand(*lead, 3, 3), t.expand(*lead, 3)[..., None]], -1)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=top.dtype, device=top.device).expand(*lead, 1, 4)
    return torch.cat([top, bottom], -2)


@_torch_api
def invert_transform(T: Array) -> Array:
    """Inverse of rigid transforms (..., 4, 4) in closed form: [R^T | -R^T t]."""
    _check_last(T, (4, 4), "T")
    Rt = T[..., :3, :3].transpose(-1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:])[..., 0])


@_torch_api
def transform_points(T: Array, points: Array) -> Array:
    """Apply transforms (..., 4, 4) to points (..., N, 3): R p + t, broadcasting over the leading dimensions."""
    _check_last(T, (4, 4), "T")
    _check_last(points, (3,), "points")
    return points @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


@_torch_api
def transform_from_parameters(axis_angle: Array, translation: Array, invert: bool = False) -> Array:
    """PoseNet output (axis-angle (..., 3), translation (..., 3)) to a 4x4 transform, as Monodepth2 does.

    M = [R | t] (rotate, then translate); with `invert` the inverse [R^T | -R^T t], which Monodepth2 uses
    for the frame before the target so that one network output direction serves both neighbours.
    """
    R = axis_angle_to_matrix(axis_angle)
    t = translation
    if invert:
        R = R.transpose(-1, -2)
        t = -(R @ t[..., None])[..., 0]
    return make_transform(R, t)


def rotation_angle(R: Array) -> Array:
    """Rotation angle in [0, pi] of rotation matrices (..., 3, 3) (robust for all angles)."""
    aa = matrix_to_axis_angle(R)
    if isinstance(aa, torch.Tensor):
        return torch.linalg.vector_norm(aa, dim=-1)
    return np.linalg.norm(aa, axis=-1)
