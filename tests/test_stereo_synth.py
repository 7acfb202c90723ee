"""Synthetic rectified speckle pairs with an exactly known disparity field.

The texture is a jittered grid of Gaussian dots, evaluated analytically at
any real-valued position, so the right image is the left texture displaced
by an exact sub-pixel disparity (no resampling of a pixel image). The two
images differ in gain, offset, blur and noise, as two real cameras do.
The tests in this file check the generator itself.
"""

from __future__ import annotations

import numpy as np

from capture.options import MatchOptions

#: The matcher's single pass (no slanted-window growth, no row check) with the generic windows
#: these synthetic pairs were tuned for: the settings match_stereo had before its options were
#: those of lipcap reconstruct.
PLAIN = MatchOptions(max_coarse_disparities=48, coarse_radius=2, lr_band=None, grow=0, grow_sigma=4.0,
                     grow_max_residual=0.5, grow_side_zncc=0.6, row_zncc=None)


class DotTexture:
    """Band-limited speckle: one Gaussian dot per ``cell`` x ``cell`` cell."""

    def __init__(self, *, cell=2.2, sigma=0.8, seed=0, extent=4096):
        rng = np.random.default_rng(seed)
        n = int(extent / cell) + 8
        self.cell, self.sigma, self.n = cell, sigma, n
        self.jx = rng.uniform(0, cell, (n, n))
        self.jy = rng.uniform(0, cell, (n, n))
        self.amp = rng.uniform(0.2, 1.0, (n, n)) * (rng.random((n, n)) < 0.7)
        self.off = 4  # cells of margin for negative coordinates

    def __call__(self, x, y):
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        c, s2 = self.cell, 2 * self.sigma**2
        cx = np.floor(x / c).astype(np.int64) + self.off
        cy = np.floor(y / c).astype(np.int64) + self.off
        out = np.zeros(np.broadcast(x, y).shape)
        reach = int(np.ceil(3.5 * self.sigma / c))
        for j in range(-reach, reach + 1):
            for i in range(-reach, reach + 1):
                gx = np.clip(cx + i, 0, self.n - 1)
                gy = np.clip(cy + j, 0, self.n - 1)
                px = (gx - self.off) * c + self.jx[gy, gx]
                py = (gy - self.off) * c + self.jy[gy, gx]
                out += self.amp[gy, gx] * np.exp(-((x - px) ** 2 + (y - py) ** 2) / s2)
        return out


def _camera(tex_values, *, gain, offset, blur, noise, rng):
    import cv2

    img = gain * tex_values + offset
    if blur > 0:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur)
    img = img + rng.normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def synthetic_pair(disparity, *, seed=0, gains=(180.0, 140.0), offsets=(10.0, 25.0), blurs=(0.0, 0.5),
                   noise=1.5, cell=2.2, sigma=0.8, order=1):
    """A rectified pair (uint8) whose true left-referenced disparity is ``disparity``.

    ``disparity`` is a float array [H, W]; the right image at ``(xr, y)`` shows
    the texture point ``x`` with ``x - d(x, y) = xr`` (solved by fixed-point
    iteration on the interpolated field, ``order`` 1 for smooth fields, 0 for
    piecewise-constant ones). Where two surface points land on one right pixel
    the nearer (larger disparity) one is seen: occlusion is exact.
    """
    from scipy.ndimage import map_coordinates

    d = np.asarray(disparity, np.float64)
    h, w = d.shape
    tex = DotTexture(cell=cell, sigma=sigma, seed=seed)
    rng = np.random.default_rng(seed + 1)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    left = tex(xx, yy)
    best = np.full((h, w), np.nan)
    for start in (d.min(), d.max()):
        x = xx + start
        for _ in range(40):
            x = xx + map_coordinates(d, [yy, x], order=order, mode="nearest")
        dx = map_coordinates(d, [yy, x], order=order, mode="nearest")
        ok = np.abs(x - dx - xx) < 1e-4
        take = ok & ~(best >= dx)
        best[take] = dx[take]
    best = np.where(np.isnan(best), d, best)
    right = tex(xx + best, yy)
    L = _camera(left, gain=gains[0], offset=offsets[0], blur=blurs[0], noise=noise, rng=rng)
    R = _camera(right, gain=gains[1], offset=offsets[1], blur=blurs[1], noise=noise, rng=rng)
    return L, R


def bump_disparity(h, w, *, base=40.0, height=12.0, tilt=0.03):
    """A smooth, face-like disparity field: a tilted plane plus a Gaussian bump."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    r2 = ((xx - w / 2) / (0.25 * w)) ** 2 + ((yy - h / 2) / (0.3 * h)) ** 2
    return base + tilt * (xx - w / 2) + height * np.exp(-r2)


def test_synthetic_pair_is_exactly_displaced():
    """With no camera differences the right image is the texture at x - d."""
    d = np.full((20, 60), 7.25)
    tex = DotTexture(seed=3)
    L, R = synthetic_pair(d, seed=3, gains=(200.0, 200.0), offsets=(0.0, 0.0), blurs=(0.0, 0.0), noise=0.0)
    yy, xx = np.mgrid[0:20, 0:60].astype(float)
    expect = np.clip(np.rint(200 * tex(xx + 7.25, yy)), 0, 255)
    assert np.abs(R.astype(float) - expect).max() <= 1.0
    assert L.std() > 20  # textured
