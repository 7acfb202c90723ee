"""The photograph preset: dense disparity of ordinary photographs, with a confidence map.

The speckle matcher (:func:`capture.match.match_stereo`) is tuned for the
rig's IR speckle: everywhere textured, same exposure in both cameras, few
occlusions. Photographs have sensor noise, untextured and repeated regions,
large occluded bands beside every foreground object and exposure
differences between the cameras; the speckle matcher's checks reject those
pixels and leave a quarter of the Middlebury Motorcycle pair unmatched.
:func:`match_photograph` is a separate pipeline for them:

1. **Noise.** The noise standard deviation of each image is estimated
   (:func:`estimate_noise`, Immerkær 1996); the checks below scale with it.
2. **Cost.** AD-census (:mod:`capture.census`): census on the grey image,
   invariant to exposure differences, plus the colour difference that tells
   repeated texture apart (its scale grows with the noise,
   ``hypot(lambda_ad, 2 sigma)``).
3. **Aggregation.** SGM along eight paths with ``P2`` lowered across image
   edges (:mod:`capture.sgm8`), winner takes all with a parabola.
4. **Left-right check** on the aggregated volume, telling occluded pixels
   from mismatches (:func:`capture.fill.left_right_check`); one step more
   tolerant above ``lr_noisy_sigma`` of noise.
5. **Noise-scaled checks.** A kept pixel needs a window standard deviation of
   at least ``texture_snr`` noise sigmas and a window ZNCC at its disparity of
   at least ``min_zncc`` times the ZNCC that noise alone leaves of a perfect
   match, ``s^2 / (s^2 + sigma^2)`` for a window of signal variance ``s^2``
   (fixed thresholds reject every pixel of a noisy image, or none of a
   clean one).
6. **Filling.** Each Felzenszwalb segment of the left image (OpenCV's
   ``ximgproc`` graph segmentation) gets a robust plane fit to its kept
   pixels (:func:`segment_planes`); its holes take the plane where the fit is
   well supported. Other occluded pixels take the background (the smaller
   disparity of their two row neighbours), other mismatches the median of
   the nearest kept pixels in eight directions (:mod:`capture.fill`).
7. **Weighted median** on the colour image over the whole map
   (:func:`capture.fill.guided_median`, the weights of OpenCV's
   ``weightedMedianFilter``): fills and isolated errors follow the image's
   object boundaries.
8. **Confidence.** 0..1 per pixel: the ZNCC for kept pixels, lower fixed
   levels for plane and background fills; pixels below ``min_confidence``
   are NaN in the disparity.

References
----------
Immerkær, J. (1996). Fast noise variance estimation. CVIU 64(2), 300-302.
Felzenszwalb, P., Huttenlocher, D. (2004). Efficient graph-based image
segmentation. IJCV 59(2), 167-181.
Hirschmüller, H. (2008). Stereo processing by semiglobal matching and
mutual information. IEEE TPAMI 30(2), 328-341.
Mei, X. et al. (2011). On building an accurate stereo matching system on
graphics hardware. ICCV Workshops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lipcap.options import Options, option

__all__ = ["PhotoOptions", "PhotoResult", "estimate_noise", "noise_scaled_zncc", "segment_planes", "match_photograph"]


@dataclass(frozen=True)
class PhotoOptions(Options):
    """Settings of :func:`match_photograph` (a :class:`lipcap.options.Options`: checked when made,
    recorded with the results, ``--set photo.KEY=VALUE`` on ``lipcap disparity --method census-sgm``).

    The defaults are tuned on the left 60 % of the Middlebury Motorcycle
    pair's columns (docs/reconstruction.md, "Photographs"). Intensities are
    in 0..255 units; the cost is in [0, 2].
    """

    census_radius_y: int = option(3, "census window half-height, px (7 x 9 window; at most 64 neighbours)",
                                  min=0, max=32)
    census_radius_x: int = option(4, "census window half-width, px", min=0, max=32)
    lambda_census: float = option(15.0, "AD-census scale of the census term, Hamming bits", min=0.0, min_open=True)
    lambda_ad: float = option(7.0, "AD-census scale of the colour difference, intensity units (grows with the "
                                   "noise as hypot(lambda_ad, 2 sigma))", min=0.0, min_open=True)
    p1: float = option(0.5, "SGM penalty of a one-step disparity change (cost units)", min=0.0)
    p2: float = option(3.0, "SGM penalty of a larger disparity change (cost units; at least p1)", min=0.0)
    p2_tau: float = option(15.0, "intensity change across which p2 halves", min=0.0, min_open=True)
    lr_tolerance: int = option(0, "largest left-right disagreement kept, disparity steps", min=0)
    lr_noisy_sigma: float = option(4.0, "above this estimated noise sigma the left-right tolerance is one step "
                                        "wider (noise makes both views' winners jitter by a step)", min=0.0)
    noise_scaled: bool = option(True, "scale the texture and ZNCC thresholds with the estimated noise (false: "
                                      "fixed_min_texture and an absolute min_zncc)")
    zncc_radius: int = option(3, "half-size of the ZNCC and texture window, px", min=1)
    min_zncc: float = option(0.3, "least window ZNCC at the disparity: a fraction of what noise leaves of a "
                                  "perfect match (noise_scaled) or absolute", min=0.0, max=1.0)
    texture_snr: float = option(1.0, "least window standard deviation, noise sigmas (noise_scaled)", min=0.0)
    fixed_min_texture: float = option(2.0, "least window standard deviation, intensity units (without "
                                           "noise_scaled)", min=0.0)
    segment_sigma: float = option(0.5, "Felzenszwalb segmentation: Gaussian smoothing, px", min=0.0)
    segment_k: float = option(200.0, "Felzenszwalb segmentation: scale k (larger: larger segments)",
                              min=0.0, min_open=True)
    segment_min_size: int = option(50, "Felzenszwalb segmentation: smallest segment, px", min=1)
    plane_min_support: float = option(0.3, "least fraction of a segment's pixels kept for its plane to fill it",
                                      min=0.0, max=1.0)
    plane_min_pixels: int = option(20, "least kept pixels of a plane fit", min=3)
    plane_max_rms: float = option(0.5, "largest robust RMS residual of a usable plane, px", min=0.0)
    median_radius: int = option(5, "weighted-median window half-size, px (0: none)", min=0)
    median_sigma: float = option(25.0, "weighted-median colour scale, intensity units", min=0.0, min_open=True)
    confidence_plane: float = option(0.5, "confidence given to plane fills", min=0.0, max=1.0)
    confidence_background: float = option(0.25, "confidence given to background and median fills",
                                          min=0.0, max=1.0)
    min_confidence: float = option(0.0, "pixels with less confidence are NaN in the disparity", min=0.0, max=1.0)

    def check(self) -> None:
        ry, rx = self.census_radius_y, self.census_radius_x
        if (2 * ry + 1) * (2 * rx + 1) - 1 > 64:  # the codes are 64-bit words
            # named: the larger of the two (the one to lower)
            name, v, other, w = ("census_radius_x", rx, "census_radius_y", ry) if rx > ry else \
                ("census_radius_y", ry, "census_radius_x", rx)
            raise ValueError(f"option {name} = {v}: with {other} = {w} the census window has more than 64 "
                             "neighbours")
        if self.p2 < self.p1:
            raise ValueError(f"option p2 = {self.p2}: must be at least p1 = {self.p1}")


@dataclass
class PhotoResult:
    """Output of :func:`match_photograph`.

    Attributes
    ----------
    disparity : float32 [H, W]
        Left-referenced disparity ``x_left - x_right``, px; NaN where the
        confidence is below ``min_confidence``.
    confidence : float32 [H, W]
        0..1: the window ZNCC where matched, ``confidence_plane`` or
        ``confidence_background`` where filled, 0 where nothing.
    matched : bool [H, W]
        Pixels kept by the left-right and noise-scaled checks.
    occluded : bool [H, W]
        Pixels the right camera does not see (filled from the background side).
    filled : bool [H, W]
        Pixels whose disparity comes from filling.
    noise_sigma : float
        Estimated image noise (intensity units), the mean of both views.
    options : dict
        The :class:`PhotoOptions` used (:meth:`lipcap.options.Options.to_dict`).
    """

    disparity: np.ndarray
    confidence: np.ndarray
    matched: np.ndarray
    occluded: np.ndarray
    filled: np.ndarray
    noise_sigma: float
    options: dict


def estimate_noise(image) -> float:
    """Standard deviation of additive white noise in a grey image (Immerkær 1996).

    Parameters
    ----------
    image : array [H, W]

    Returns
    -------
    float
        Noise sigma in the image's intensity units.

    Notes
    -----
    The image is convolved with the difference of two Laplacians, which
    cancels smooth intensity to second order; the mean absolute response
    times ``sqrt(pi / 2) / 6`` is the noise sigma. Pixels on strong edges
    (the brightest 10 % of the Sobel gradient) are left out, as they carry
    structure, not noise. scikit-image's ``estimate_sigma`` would need
    PyWavelets, which the project does not use; the convolution is OpenCV's.
    """
    import cv2

    a = np.asarray(image, np.float32)
    if a.ndim != 2 or min(a.shape) < 3:
        raise ValueError(f"image must be 2-D and at least 3 x 3, got shape {a.shape}")
    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    r = np.abs(cv2.filter2D(a, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT))[1:-1, 1:-1]
    g = np.hypot(cv2.Sobel(a, cv2.CV_32F, 1, 0), cv2.Sobel(a, cv2.CV_32F, 0, 1))[1:-1, 1:-1]
    flat = g <= np.percentile(g, 90)
    return float(np.sqrt(np.pi / 2) / 6 * r[flat].mean()) if flat.any() else 0.0


def _box(a, r):
    import cv2

    return cv2.boxFilter(a, cv2.CV_32F, (2 * r + 1, 2 * r + 1), normalize=True, borderType=cv2.BORDER_REFLECT)


def noise_scaled_zncc(left, right, disparity, *, radius: int, noise_sigma: float):
    """Window ZNCC of the right image warped by ``disparity``, and what noise alone leaves of it.

    Parameters
    ----------
    left, right : float32 [H, W]
        Grey rectified pair.
    disparity : float32 [H, W]
        NaN where none (compared at 0).
    radius : int, keyword-only
        Box window half-size.
    noise_sigma : float, keyword-only
        Noise sigma of each image.

    Returns
    -------
    zncc : float32 [H, W]
        In [-1, 1]; 0 where a window has no variance.
    expected : float32 [H, W]
        ``s^2 / (s^2 + sigma^2)`` with ``s^2`` the left window's variance less
        the noise variance: the ZNCC of a perfect match between two views
        each with independent noise of ``sigma``.
    std : float32 [H, W]
        The left window's standard deviation.
    """
    import cv2

    L = np.ascontiguousarray(left, np.float32)
    h, w = L.shape
    xs = (np.arange(w, dtype=np.float32)[None, :] - np.nan_to_num(disparity)).astype(np.float32)
    ys = np.ascontiguousarray(np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)))
    Rw = cv2.remap(np.ascontiguousarray(right, np.float32), xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    mL, mR = _box(L, radius), _box(Rw, radius)
    vL = np.maximum(_box(L * L, radius) - mL * mL, 0)
    vR = np.maximum(_box(Rw * Rw, radius) - mR * mR, 0)
    den = np.sqrt(vL * vR)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(den > 1e-6, (_box(L * Rw, radius) - mL * mR) / den, 0.0)
        s2 = np.maximum(vL - noise_sigma**2, 0)
        expected = np.where(s2 + noise_sigma**2 > 0, s2 / (s2 + noise_sigma**2), 0.0)
    return z.astype(np.float32), expected.astype(np.float32), np.sqrt(vL).astype(np.float32)


def segment_planes(labels, disparity, valid, *, iterations: int = 4, min_pixels: int = 20):
    """Robust plane ``d = a x + b y + c`` per segment, fitted to its valid pixels.

    Parameters
    ----------
    labels : int [H, W]
        Segment index per pixel (0 .. n-1).
    disparity : float32 [H, W]
    valid : bool [H, W]
        Pixels the fits use.
    iterations : int, keyword-only
        Reweighting passes (Tukey biweight, scale from the median absolute
        residual).
    min_pixels : int, keyword-only
        Segments with fewer valid pixels get no plane.

    Returns
    -------
    planes : float64 [n, 3]
        ``(a, b, c)``, NaN where no plane.
    support : int64 [n]
        Valid pixels per segment.
    rms : float64 [n]
        Weighted RMS residual of the inliers, px.

    Notes
    -----
    Iteratively reweighted least squares done for all segments at once with
    ``np.bincount`` sums and one batched 3 x 3 solve per pass (a per-segment
    RANSAC in Python would loop over thousands of segments).
    """
    lab = np.asarray(labels).ravel()
    n = int(lab.max()) + 1 if lab.size else 0
    m = np.asarray(valid, bool).ravel() & np.isfinite(np.asarray(disparity).ravel())
    h, w = np.asarray(labels).shape
    yy, xx = np.divmod(np.arange(h * w), w)
    s, x, y = lab[m], xx[m].astype(np.float64), yy[m].astype(np.float64)
    d = np.asarray(disparity, np.float64).ravel()[m]
    support = np.bincount(s, minlength=n)
    # centre the coordinates per segment for a well-conditioned solve
    cnt = np.maximum(support, 1)
    cx, cy = np.bincount(s, x, n) / cnt, np.bincount(s, y, n) / cnt
    u, v = x - cx[s], y - cy[s]
    wgt = np.ones_like(d)
    planes = np.full((n, 3), np.nan)
    rms = np.full(n, np.nan)
    for it in range(iterations + 1):
        terms = [u * u, u * v, u, v * v, v, np.ones_like(u), u * d, v * d, d]
        S = [np.bincount(s, wgt * t, n) for t in terms]
        A = np.stack([np.stack([S[0], S[1], S[2]], -1), np.stack([S[1], S[3], S[4]], -1),
                      np.stack([S[2], S[4], S[5]], -1)], -2)
        b = np.stack([S[6], S[7], S[8]], -1)
        ok = (support >= min_pixels) & (np.abs(np.linalg.det(A)) > 1e-9 * np.maximum(S[5], 1) ** 3)
        sol = np.full((n, 3), np.nan)
        if ok.any():
            sol[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
        r = d - (sol[s, 0] * u + sol[s, 1] * v + sol[s, 2])
        ar = np.abs(r)
        # per-segment median absolute residual: sort by segment then residual
        order = np.lexsort((ar, s))
        first = np.concatenate([[0], np.cumsum(support)[:-1]])
        med = np.full(n, np.nan)
        has = support > 0
        med[has] = ar[order][first[has] + support[has] // 2]
        scale = np.maximum(4.685 * 1.4826 * np.nan_to_num(med[s], nan=1.0), 0.5)
        t = np.clip(ar / scale, 0, 1)
        wgt = np.where(np.isfinite(r), (1 - t * t) ** 2, 0.0)
        sw = np.bincount(s, wgt, n)
        rms = np.sqrt(np.bincount(s, wgt * np.nan_to_num(r) ** 2, n) / np.maximum(sw, 1e-12))
        planes = sol
    # back to image coordinates: d = a (x - cx) + b (y - cy) + c
    out = planes.copy()
    out[:, 2] = planes[:, 2] - planes[:, 0] * cx - planes[:, 1] * cy
    return out, support, rms


def _grey(a):
    return a.mean(axis=2) if a.ndim == 3 else a


def _colour(img, name):
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 4:
        a = a[..., :3]
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
        raise ValueError(f"{name} must be [H, W] or [H, W, 3], got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or a.dtype == bool:
        raise TypeError(f"{name} must be a numeric image, got dtype {a.dtype}")
    return np.ascontiguousarray(a, np.float32)


def _checks(Lg, Rg, d, matched, noise_sigma, o):
    """The noise-scaled (or fixed) texture and ZNCC checks; returns (kept, zncc).

    The ZNCC is taken at the 5 x 5 median of the winners: a per-pixel winner
    jitters by a pixel on noisy images towards whatever right pixel matches
    the left pixel's noise (the AD term), and the warped right image then
    copies the left image's noise, a correlation no real match has.
    """
    import cv2

    smooth = cv2.medianBlur(np.ascontiguousarray(d, np.float32), 5)
    z, expected, std = noise_scaled_zncc(Lg, Rg, smooth, radius=o.zncc_radius, noise_sigma=noise_sigma)
    if o.noise_scaled:
        textured = std >= o.texture_snr * noise_sigma
        good = z >= o.min_zncc * expected
    else:
        textured = std >= o.fixed_min_texture
        good = z >= o.min_zncc
    return matched & textured & good, z


def _fill(d, keep, occluded, labels, o):
    """Plane fills per segment, then background and median fills; returns (disparity, plane_filled)."""
    from capture.fill import fill_background, fill_median8  # numba: lazy, as in match_photograph

    planes, support, rms = segment_planes(labels, d, keep, min_pixels=o.plane_min_pixels)
    area = np.bincount(labels.ravel(), minlength=len(support))
    usable = np.isfinite(planes[:, 0]) & (support >= o.plane_min_support * area) & (rms <= o.plane_max_rms)
    h, w = d.shape
    yy, xx = np.mgrid[0:h, 0:w]
    p = planes[labels]
    plane_d = (p[..., 0] * xx + p[..., 1] * yy + p[..., 2]).astype(np.float32)
    by_plane = ~keep & usable[labels]
    out = np.where(keep, d, np.nan).astype(np.float32)
    out[by_plane] = plane_d[by_plane]
    rest = ~keep & ~by_plane
    out = fill_background(out, rest & occluded)
    out = fill_median8(out, rest & ~occluded)
    # what neither reached (a row with no kept pixel): the background fill of the whole map
    left = ~np.isfinite(out)
    if left.any():
        out = fill_background(np.where(left, np.nan, out), left)
        out[~np.isfinite(out)] = np.nanmin(out) if np.isfinite(out).any() else 0.0
    return out, by_plane


def match_photograph(left, right, *, min_disparity: int, num_disparities: int,
                     options: PhotoOptions = PhotoOptions()) -> PhotoResult:
    """Dense disparity and confidence of a rectified pair of photographs (see the module notes).

    Parameters
    ----------
    left, right : array [H, W] or [H, W, 3]
        Rectified images in 0..255 units (colour in any channel order, the
        same for both).
    min_disparity, num_disparities : int, keyword-only
        Candidates ``min_disparity .. min_disparity + num_disparities - 1``.
    options : PhotoOptions, keyword-only

    Returns
    -------
    PhotoResult
    """
    import cv2

    # the numba kernels are imported here, not at the top: capture.options imports PhotoOptions, and
    # lipcap --help must not load numba
    from capture.census import adcensus_cost_volume
    from capture.fill import guided_median, left_right_check
    from capture.sgm8 import right_winners, sgm8_aggregate, winners

    if not isinstance(options, PhotoOptions):
        raise TypeError(f"options must be a PhotoOptions, got {type(options).__name__}")
    if isinstance(num_disparities, bool) or int(num_disparities) != num_disparities or num_disparities < 1:
        raise ValueError(f"num_disparities must be a positive integer, got {num_disparities!r}")
    if isinstance(min_disparity, bool) or int(min_disparity) != min_disparity:
        raise ValueError(f"min_disparity must be an integer, got {min_disparity!r}")
    o = options
    Lc, Rc = _colour(left, "left"), _colour(right, "right")
    if Lc.shape != Rc.shape:
        raise ValueError(f"left and right differ in shape: {Lc.shape} and {Rc.shape}")
    if min(Lc.shape[:2]) < 8:
        raise ValueError(f"images must be at least 8 x 8 pixels, got {Lc.shape[1]} x {Lc.shape[0]}")
    d0, n = int(min_disparity), int(num_disparities)
    Lg, Rg = _grey(Lc), _grey(Rc)
    sigma = 0.5 * (estimate_noise(Lg) + estimate_noise(Rg))
    # the colour difference of a true match grows with the noise (by about 2 sigma): so does its scale
    lam_ad = float(np.hypot(o.lambda_ad, 2 * sigma))
    C = adcensus_cost_volume(Lc, Rc, min_disparity=d0, num_disparities=n, radius_y=o.census_radius_y,
                             radius_x=o.census_radius_x, lambda_census=o.lambda_census, lambda_ad=lam_ad)
    S = sgm8_aggregate(C, Lg, p1=o.p1, p2=o.p2, tau=o.p2_tau)
    del C
    k, off, _, _ = winners(S)
    kr = right_winners(S, min_disparity=d0)
    del S
    tol = o.lr_tolerance + int(sigma > o.lr_noisy_sigma)
    consistent, occluded = left_right_check(k, kr, min_disparity=d0, tolerance=tol)
    d = (d0 + k + off).astype(np.float32)
    keep, z = _checks(Lg, Rg, d, consistent, sigma, o)
    u8 = np.clip(np.rint(Lc if Lc.ndim == 3 else np.repeat(Lc[..., None], 3, 2)), 0, 255).astype(np.uint8)
    seg = cv2.ximgproc.segmentation.createGraphSegmentation(o.segment_sigma, o.segment_k, o.segment_min_size)
    labels = seg.processImage(u8)
    filled_d, by_plane = _fill(d, keep, occluded, labels, o)
    if o.median_radius:
        filled_d = guided_median(filled_d, Lc, np.ones(keep.shape, bool), radius=o.median_radius, sigma=o.median_sigma)
    filled = ~keep
    conf = np.where(keep, np.clip(z, 0, 1), np.where(by_plane, o.confidence_plane, o.confidence_background))
    conf = conf.astype(np.float32)
    out = np.where(conf >= o.min_confidence, filled_d, np.nan).astype(np.float32) if o.min_confidence > 0 else filled_d
    return PhotoResult(disparity=out, confidence=conf, matched=keep, occluded=occluded & ~keep, filled=filled,
                       noise_sigma=float(sigma), options=o.to_dict())
