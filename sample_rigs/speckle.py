"""The projectors' random dot patterns and the skin's procedural albedo.

Both are functions of where a surface point *is on the object*, never of the
viewing camera: the speckle of a point depends only on the projector ray
through it (its pattern coordinates), the skin texture only on the point's
position on the reference (rest) face. So every camera sees the same value
at the same surface point, and texture and markers move with the skin.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["dot_pattern", "pattern_lookup", "skin_albedo", "skin_albedo_coarse", "PATTERN_OVERSAMPLE"]

#: pattern raster samples per projector pixel (the raster is band-limited: dots
#: are Gaussians of ``dot_sigma_px`` projector pixels, several raster samples wide)
PATTERN_OVERSAMPLE = 2


@functools.lru_cache(maxsize=4)
def _pattern(seed: int, width: int, height: int, sigma: float, density: float) -> np.ndarray:
    import cv2

    rng = np.random.default_rng([int(seed), 0x5BECC1E])
    os_ = PATTERN_OVERSAMPLE
    n = rng.poisson(density * width * height)
    # dot centres in projector pixels (pixel centres on integers), brightness varies a little
    u = rng.uniform(-0.5, width - 0.5, n)
    v = rng.uniform(-0.5, height - 0.5, n)
    a = rng.uniform(0.65, 1.0, n)
    H, W = height * os_, width * os_
    img = np.zeros((H + 2, W + 2), np.float64)
    # bilinear splat of each dot's impulse at its sub-sample position (raster index of
    # projector pixel u is (u + 0.5) * os - 0.5), then a Gaussian: a band-limited dot field
    x = (u + 0.5) * os_ - 0.5 + 1
    y = (v + 0.5) * os_ - 0.5 + 1
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(img, (np.clip(y0 + dy, 0, H + 1), np.clip(x0 + dx, 0, W + 1)), a * w)
    s = sigma * os_
    img = cv2.GaussianBlur(img, (0, 0), s, borderType=cv2.BORDER_CONSTANT) * (2 * np.pi * s * s)
    img = img[1:-1, 1:-1]
    out = np.clip(img, 0, None) / max(1.0, np.percentile(img, 99.9))
    out = out.astype(np.float32)
    out.setflags(write=False)
    return out


def dot_pattern(projector) -> np.ndarray:
    """The projector's pattern raster [H * 2, W * 2] float32 (0..1), deterministic in its seed.

    Dots are placed uniformly at random (Poisson, ``projector.density`` per
    projector pixel) with brightness 0.65..1 and a Gaussian profile of
    ``projector.dot_sigma_px`` projector pixels (a band-limited pattern, so
    point sampling does not alias). Raster sample ``(i, j)`` is projector
    pixel position ``((j + 0.5) / 2 - 0.5, (i + 0.5) / 2 - 0.5)``.
    """
    w, h = projector.size
    return _pattern(int(projector.seed), int(w), int(h), float(projector.dot_sigma_px), float(projector.density))


def pattern_lookup(projector, uv) -> np.ndarray:
    """Pattern intensity [N] at projector pixel positions ``uv`` [N, 2] (bilinear; 0 outside)."""
    import cv2

    pat = dot_pattern(projector)
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    if len(uv) == 0:
        return np.zeros(0)
    os_ = PATTERN_OVERSAMPLE
    x = ((uv[:, 0] + 0.5) * os_ - 0.5).astype(np.float32)
    y = ((uv[:, 1] + 0.5) * os_ - 0.5).astype(np.float32)
    n = len(x)
    cols = 4096
    rows = -(-n // cols)
    xm = np.full(rows * cols, -10, np.float32)
    ym = np.full(rows * cols, -10, np.float32)
    xm[:n], ym[:n] = x, y
    out = cv2.remap(pat, xm.reshape(rows, cols), ym.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.ravel()[:n].astype(np.float64)


def _noise(p, scale_mm, seed, n_waves=12):
    """Smooth pseudo-random field: a sum of plane waves of one spatial scale (rest mm)."""
    rng = np.random.default_rng([seed, int(scale_mm * 1000)])
    d = rng.normal(size=(n_waves, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    k = d * (2 * np.pi / scale_mm) * rng.uniform(0.7, 1.3, (n_waves, 1))
    ph = rng.uniform(0, 2 * np.pi, n_waves)
    return np.sin(p @ k.T + ph).sum(axis=1) / np.sqrt(n_waves / 2)


def skin_albedo(rest_points, *, seed: int = 7, lip_outline=None, coarse=None) -> np.ndarray:
    """Procedural skin albedo [N, 3] (linear RGB, 0..1) at points on the reference face.

    Parameters
    ----------
    rest_points : ndarray [N, 3]
        Positions on the reference (rest) face, mm: the texture is attached
        to the skin and moves with it.
    seed : int
        The texture (the same talker always has the same skin).
    lip_outline : ndarray [K, 3], optional
        Closed lip outline (reference face): inside it (seen along z) the
        skin is lip-red, blended over 1 mm. Default: an ellipse around the
        mouth (the face frame's origin).
    coarse : ndarray [N, 3], optional
        The coarse part (:func:`skin_albedo_coarse`) at these points, e.g.
        interpolated from the mesh vertices; computed here when omitted.

    Notes
    -----
    A base skin tone with redder lips, modulated by smooth band-limited noise
    at 5 and 18 mm (blotches, tone: the coarse part) and at 1.5 mm (pores),
    all functions of the reference position.
    """
    p = np.asarray(rest_points, np.float64).reshape(-1, 3)
    if coarse is None:
        coarse = skin_albedo_coarse(p, seed=seed, lip_outline=lip_outline)
    fine = 0.05 * _noise(p, 1.5, seed, n_waves=6)
    return np.clip(coarse * (1 + fine[:, None]), 0, 1)


def skin_albedo_coarse(rest_points, *, seed: int = 7, lip_outline=None) -> np.ndarray:
    """The smooth part of :func:`skin_albedo` (tone, blotches and lip colour) [N, 3]."""
    p = np.asarray(rest_points, np.float64).reshape(-1, 3)
    base = np.array([0.72, 0.50, 0.40])
    t = 0.07 * _noise(p, 5.0, seed) + 0.08 * _noise(p, 18.0, seed)
    if lip_outline is None:
        lip = np.exp(-(((p[:, 0] / 27.0) ** 2 + (p[:, 1] / 11.0) ** 2) ** 2))
    else:
        from matplotlib.path import Path as _Path
        from scipy.spatial import cKDTree

        ol = np.asarray(lip_outline, np.float64)[:, :2]
        inside = _Path(ol).contains_points(p[:, :2])
        dense = np.concatenate([np.linspace(a, b, 8, endpoint=False) for a, b in zip(ol, np.roll(ol, -1, 0))])
        d, _ = cKDTree(dense).query(p[:, :2])
        lip = np.clip(0.5 + np.where(inside, d, -d) / 1.0, 0, 1)
    col = base[None, :] * (1 + t[:, None])
    col = col * (1 - lip[:, None]) + np.array([0.62, 0.30, 0.30])[None, :] * (1 + 0.5 * t[:, None]) * lip[:, None]
    return np.clip(col, 0, 1)
