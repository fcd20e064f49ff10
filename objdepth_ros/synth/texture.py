"""Band-limited textures of the synthetic world: noise tiles, their Gaussian pyramid, footprint filtering.

One ray per pixel point-samples a texture; detail finer than the pixel's footprint on the surface then
aliases into noise that changes from frame to frame. Here every texture lookup is prefiltered by that
footprint instead (`filter_px` > 0): a surface coordinate carries its derivatives per image pixel (`Coord`),
the pixel's Gaussian footprint on the surface follows from them (`footprint`; its long axis is
depth / focal length / |cos(incidence)| times the std), the noise tiles are read from a Gaussian pyramid
at the level of that footprint (`NoiseTextures`; optionally with several taps along the long axis:
anisotropic filtering), and stripe patterns (lane markings, grout, windows, car glass, wheels, lamps) take
their exact box-filtered coverage (`band`, `pulses`, `disc`). With `filter_px = 0` every lookup is the
plain point sample of the renderer before filtering, byte for byte.

Filtered lookups go through torch's `grid_sample` on two neighbouring pyramid levels at a time (two
channels), several times cheaper than NumPy gathers; point samples stay in NumPy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional

_BOX = np.sqrt(12.0)  # width of the box filter with the variance of a unit-std Gaussian
_TAP_GAP = 2.5  # anisotropic taps are spaced this many tap stds apart (their sum stays smooth)
_LEVEL0_SIGMA = 0.5  # texels: blur of the raw tile read bilinearly (its spectrum ends at 0.45 cycles/texel)


def make_tiles(seed: int, size: int) -> np.ndarray:
    """Two periodic multi-scale noise tiles (2, size, size) in [0, 1]: 1/f spectrum, so every scale has detail."""
    rng = np.random.default_rng([int(seed), 7919])
    f = np.fft.fftfreq(size)
    radius = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    radius[0, 0] = 1.0
    amplitude = radius ** -0.75  # flatter than 1/f: texel-scale detail stays visible on near surfaces
    amplitude[0, 0] = 0.0
    amplitude[radius > 0.45] = 0.0  # no energy above ~Nyquist of the texel grid
    tiles = []
    for _ in range(2):
        spectrum = np.fft.fft2(rng.standard_normal((size, size))) * amplitude
        tile = np.real(np.fft.ifft2(spectrum))
        tile = (tile - tile.mean()) / tile.std()
        tiles.append(np.clip(0.5 + 0.2 * tile, 0.0, 1.0))
    return np.stack(tiles).astype(np.float32)


def make_pyramid(tiles: np.ndarray) -> np.ndarray:
    """Gaussian pyramid (2, L + 1, n, n) of tiles (2, n, n), L = log2(n), every level at full resolution.

    Level j is the tile blurred periodically (in Fourier space) to a total std of 0.5 * 2^j texels; level L
    is practically the tile's mean.
    """
    n = tiles.shape[-1]
    f = np.fft.fftfreq(n)
    r2 = f[:, None] ** 2 + f[None, :] ** 2
    spectrum = np.fft.fft2(tiles.astype(np.float64))
    out = [tiles]
    for j in range(1, int(np.log2(n)) + 1):
        extra = (_LEVEL0_SIGMA * 2.0**j) ** 2 - _LEVEL0_SIGMA**2
        out.append(np.real(np.fft.ifft2(spectrum * np.exp(-2 * np.pi**2 * extra * r2))).astype(np.float32))
    return np.stack(out, 1)


def _pad(tiles: np.ndarray) -> np.ndarray:
    """Append the first row and column after the last ones (periodic), so a bilinear lookup never wraps."""
    size = tiles.shape[-1]
    return np.ascontiguousarray(np.concatenate([tiles, tiles[..., :1, :]], -2)[..., list(range(size)) + [0]])


@dataclass
class Coord:
    """Surface coordinate(s) x at the shaded points and their change per image pixel along u and v.

    `du`/`dv` are None when textures are point-sampled; the arithmetic below keeps derivatives exact for the
    affine maps the materials use (offsets, scales, rotations, selections between faces).
    """

    x: np.ndarray
    du: np.ndarray | None = None
    dv: np.ndarray | None = None

    def __getitem__(self, i) -> Coord:
        return Coord(self.x[i], None if self.du is None else self.du[i], None if self.dv is None else self.dv[i])

    def _map(self, fx, fd) -> Coord:
        return Coord(fx(self.x), None if self.du is None else fd(self.du), None if self.dv is None else fd(self.dv))

    def __add__(self, offset) -> Coord:
        return self._map(lambda x: x + offset, lambda d: d)

    def __mul__(self, k) -> Coord:
        return self._map(lambda x: x * k, lambda d: d * k)

    def __truediv__(self, k) -> Coord:
        return self._map(lambda x: x / k, lambda d: d / k)

    def __abs__(self) -> Coord:
        sign = np.sign(self.x)
        return self._map(np.abs, lambda d: d * sign)

    def width(self, sigma_px: float) -> np.ndarray | None:
        """Width of the box filter with the variance of the pixel footprint along this coordinate."""
        if self.du is None:
            return None
        return np.sqrt(np.square(self.du) + np.square(self.dv)) * np.float32(_BOX * sigma_px)


def pick(cond: np.ndarray, a: Coord, b: Coord) -> Coord:
    """Per point a where cond else b."""
    if a.du is None:
        return Coord(np.where(cond, a.x, b.x))
    return Coord(np.where(cond, a.x, b.x), np.where(cond, a.du, b.du), np.where(cond, a.dv, b.dv))


def _ramp(s: np.ndarray) -> np.ndarray:
    return np.clip(s, 0.0, 1.0)


def band(c: Coord, lo, hi, sigma_px: float) -> np.ndarray:
    """Fraction of the pixel footprint along c inside (lo, hi): the box-filtered indicator (point: lo < c < hi)."""
    w = c.width(sigma_px)
    if w is None:
        return ((c.x > lo) & (c.x < hi)).astype(np.float64)
    inv = 1 / np.maximum(w, np.float32(1e-12))
    return _ramp((c.x - lo) * inv + 0.5) - _ramp((c.x - hi) * inv + 0.5)


def _pulse_integral(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Integral from 0 to x of the period-1 pulse train that is 1 where frac(x) is in [lo, hi)."""
    whole = np.floor(x)
    return whole * (hi - lo) + np.clip(x - whole, lo, hi) - lo


def pulses(c: Coord, lo: float, hi: float, sigma_px: float) -> np.ndarray:
    """Box-filtered period-1 pulse train along c (in periods): 1 where frac(c) in [lo, hi) when point-sampled."""
    w = c.width(sigma_px)
    if w is None:
        f = c.x - np.floor(c.x)
        return ((f >= lo) & (f < hi)).astype(np.float64)
    # beyond a few periods per footprint the train is its duty cycle (and the integral loses precision)
    wide = w > 4.0
    w = np.clip(w, 1e-12, 4.0)
    cover = (_pulse_integral(c.x + w / 2, lo, hi) - _pulse_integral(c.x - w / 2, lo, hi)) / w
    return np.where(wide, hi - lo, np.clip(cover, 0.0, 1.0))


def disc(dist2: np.ndarray, w: np.ndarray | None, radius: float) -> np.ndarray:
    """Coverage of a disc of `radius` at squared distance dist2 from its centre, edge box-filtered over w."""
    if w is None:
        return (dist2 < radius**2).astype(np.float64)
    return _ramp((radius - np.sqrt(dist2)) / np.maximum(w, 1e-12) + 0.5)


@dataclass
class Footprint:
    """Gaussian pixel footprint in surface metres: std along its long axis; for anisotropic filtering also the
    std along its short axis and the long axis' direction (ea, eb) in (a, b)."""

    major: np.ndarray
    minor: np.ndarray | None = None
    ea: np.ndarray | None = None
    eb: np.ndarray | None = None


def footprint(a: Coord, b: Coord, sigma_px: float, axes: bool = True) -> Footprint | None:
    """Footprint of a Gaussian pixel filter of std `sigma_px` on the surface with coordinates (a, b) (only its
    long axis' std unless `axes`); None if the coordinates have no derivatives (point sampling)."""
    if a.du is None:
        return None
    au, av, bu, bv = (np.float32(sigma_px) * d.astype(np.float32, copy=False) for d in (a.du, a.dv, b.du, b.dv))
    A, B, C = au * au + av * av, au * bu + av * bv, bu * bu + bv * bv  # covariance [[A, B], [B, C]]
    half_diff = 0.5 * (A - C)
    d = np.hypot(half_diff, B)
    mean = 0.5 * (A + C)
    major = np.fmin(np.sqrt(mean + d), np.float32(1e6))  # fmin: grazing rays (inf) become merely huge
    if not axes:
        return Footprint(major)
    # short axis from the Jacobian's determinant, not sqrt(mean - d): no cancellation when the footprint is long
    minor = np.fmin(np.abs(au * bv - av * bu) / np.maximum(major, np.float32(1e-30)), np.float32(1e6))
    cos2 = np.where(d > 0, half_diff / np.where(d > 0, d, 1.0), 1.0)  # cos of twice the long axis' angle
    ea = np.sqrt(np.clip(0.5 * (1 + cos2), 0.0, 1.0))
    return Footprint(major, minor, ea, np.copysign(np.sqrt(np.clip(0.5 * (1 - cos2), 0.0, 1.0)), B))


def bilinear(tile: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bilinear, periodic lookup of a padded tile (n + 1, n + 1) at texel coordinates (a = column, b = row)."""
    n = tile.shape[1] - 1
    flat = tile.reshape(-1)
    a0, b0 = np.floor(a), np.floor(b)
    fa, fb = (a - a0).astype(np.float32), (b - b0).astype(np.float32)
    i = (b0.astype(np.int64) & (n - 1)) * (n + 1) + (a0.astype(np.int64) & (n - 1))
    top = flat[i] * (1 - fa) + flat[i + 1] * fa
    i += n + 1
    bottom = flat[i] * (1 - fa) + flat[i + 1] * fa
    return top * (1 - fb) + bottom * fb


class NoiseTextures:
    """The two noise tiles of a drive (0 = fine, 1 = coarse layer): point-sampled, or filtered by footprints."""

    def __init__(self, seed: int, size: int, filtered: bool):
        tiles = make_tiles(seed, size)
        self.size = size
        self.padded = _pad(tiles)  # (2, n + 1, n + 1) for NumPy point samples
        self.margin = size // 4  # texels of periodic padding around the filtering images: room for the taps
        self.pyramids = None
        if filtered:
            # per tile (L + 1, n + 2 margin + 1, same): grid_sample reads two neighbouring levels as 2 channels
            wrap = np.arange(-self.margin, size + self.margin + 1) % size
            self.pyramids = torch.from_numpy(np.ascontiguousarray(make_pyramid(tiles)[:, :, wrap][..., wrap]))

    def sample(self, a: np.ndarray, b: np.ndarray, texels: tuple[float, float], fp: Footprint | None,
               max_taps: int) -> tuple[np.ndarray, np.ndarray]:
        """Values of both tiles, with `texels` metres per texel, at surface coordinates (a, b) in metres.

        Filtered by the pixel footprint `fp` (None: point samples): each tile is read at the pyramid level of
        the footprint's short axis, with up to `max_taps` taps spread along its long axis (anisotropic
        filtering of surfaces seen at grazing angles).
        """
        if fp is None or self.pyramids is None:
            return tuple(bilinear(self.padded[i], a / t, b / t) for i, t in enumerate(texels))
        n, margin, top = self.size, self.margin, self.pyramids.shape[1] - 1
        width = n + 2 * margin  # grid units: texel i of the tile is at (i + margin) / width * 2 - 1
        k = np.float32(12.0 / _TAP_GAP**2)  # n taps spaced _TAP_GAP tap stds apart: n^2 >= k rho^2 - (k - 1)
        half = np.float32(_LEVEL0_SIGMA)
        cols = []
        for layer, texel in enumerate(texels):
            major = np.maximum(fp.major * np.float32(1 / texel), half)
            if max_taps > 1:
                minor = np.maximum(fp.minor * np.float32(1 / texel), half)
                taps = np.sqrt(np.maximum(k * np.square(major / minor) - (k - 1), 1))
                taps = np.minimum(np.ceil(taps - 1e-4), max_taps).astype(np.int16)
                sigma = np.maximum(minor, major * np.sqrt(k / (np.square(taps, dtype=np.float32) + (k - 1))))
            else:
                taps, sigma = np.ones(len(major), np.int16), major
            level = np.minimum(np.log2(sigma * (1 / half)), top)
            j = np.minimum(level.astype(np.int16), top - 1)  # levels j and j + 1 are read
            x, y = a * (1.0 / (texel * n)), b * (1.0 / (texel * n))  # in tile periods, then grid units
            x = ((x - np.floor(x)) * (2 * n / width)).astype(np.float32) + np.float32(2 * margin / width - 1)
            y = ((y - np.floor(y)) * (2 * n / width)).astype(np.float32) + np.float32(2 * margin / width - 1)
            cols.append((((layer * top + j) * (max_taps + 1) + taps).astype(np.int16), x, y, level - j, major, sigma))
        # all lookups of both tiles at once: points sorted by (tile, level pair, taps), read pair by pair
        key = np.concatenate([c[0] for c in cols])
        order = np.argsort(key, kind="stable")
        key, x, y, frac = (np.concatenate(c)[order] for c in list(zip(*cols))[:4])
        taps = key % (max_taps + 1)
        counts = np.bincount(key, minlength=2 * top * (max_taps + 1))
        block_taps = np.tile(np.arange(max_taps + 1), 2 * top)
        point_start = np.concatenate([[0], np.cumsum(counts)])
        tap_start = np.concatenate([[0], np.cumsum(counts * block_taps)])
        blocks = np.nonzero(counts)[0]
        centre = np.stack([x, y], -1)
        if max_taps == 1:
            grid = centre
        else:  # taps along the long axis, spaced so that their variance adds up to the footprint's
            grid = np.empty((tap_start[-1], 2), dtype=np.float32)  # all taps' positions in grid units
            major, sigma = (np.concatenate(c)[order] for c in list(zip(*cols))[4:])
            spacing = np.sqrt(12 * np.maximum(np.square(major) - np.square(sigma), 0) / np.maximum(taps**2 - 1, 1))
            ea, eb = (np.concatenate([e, e])[order] for e in (fp.ea, fp.eb))
            step = np.stack([spacing * ea, spacing * eb], -1) * np.float32(2 / width)
            for blk in blocks:
                m, p0, p1 = block_taps[blk], point_start[blk], point_start[blk + 1]
                rank = (np.arange(m, dtype=np.float32) - np.float32(0.5 * (m - 1)))[None, :, None]
                grid[tap_start[blk]:tap_start[blk + 1]].reshape(-1, m, 2)[:] = \
                    centre[p0:p1, None] + step[p0:p1, None] * rank
            # taps of the few points that reach beyond the padding: back by whole tile periods
            reach = np.abs(step) * (0.5 * (taps - 1)).astype(np.float32)[:, None] + np.abs(centre)
            far = np.nonzero((reach[:, 0] > 1) | (reach[:, 1] > 1))[0]
            if len(far):
                m = taps[far].astype(np.int64)
                first = tap_start[key[far]] + (far - point_start[key[far]]) * m
                idx = np.repeat(first - np.cumsum(m) + m, m) + np.arange(m.sum())
                grid[idx] -= np.round(grid[idx] * (width / (2 * n))) * np.float32(2 * n / width)
        grid = torch.from_numpy(grid)
        out = np.empty(len(key), dtype=np.float32)
        pair_of = blocks // (max_taps + 1)
        for pair in np.unique(pair_of):
            mine = blocks[pair_of == pair]
            layer, j = divmod(int(pair), top)
            t0, t1 = tap_start[mine[0]], tap_start[mine[-1] + 1]
            both = functional.grid_sample(self.pyramids[layer, j:j + 2][None], grid[t0:t1].view(1, 1, -1, 2),
                                          mode="bilinear", padding_mode="border", align_corners=True)
            both = both.numpy().reshape(2, -1)
            for blk in mine:  # mean over each point's taps, then between the two levels
                m, p0, p1 = block_taps[blk], point_start[blk], point_start[blk + 1]
                below, above = both[:, tap_start[blk] - t0:tap_start[blk + 1] - t0].reshape(2, -1, m).mean(-1) \
                    if m > 1 else both[:, tap_start[blk] - t0:tap_start[blk + 1] - t0]
                out[p0:p1] = below + frac[p0:p1] * (above - below)
        result = np.empty_like(out)
        result[order] = out
        return result[:len(a)], result[len(a):]
