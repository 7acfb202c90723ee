"""Detection of painted blue markers in colour images.

Skin reflects red more than green and green more than blue; blue paint
reverses that. The *blueness* ``b - max(r, g)`` separates the two without a
colour calibration, under uneven light (it scales with the illumination, so
the threshold is taken relative to the image's own blueness distribution).
Connected components of the thresholded blueness are split into point
markers (compact dots) and contour markers (long painted lines); dots get a
sub-pixel centroid weighted by their blueness.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["MarkerDetections", "blueness", "detect_faint_markers", "detect_markers", "detect_take_markers"]


@dataclass
class MarkerDetections:
    """Markers found in one image.

    Attributes
    ----------
    dots : float array [n, 2]
        Sub-pixel centroids (x, y) of point markers, pixels.
    dot_areas : float array [n]
        Their areas in pixels.
    contour_pixels : float array [m, 2]
        Blueness-weighted centres of contour-marker pixels (x, y), sampled
        along the painted lines.
    """

    dots: np.ndarray
    dot_areas: np.ndarray
    contour_pixels: np.ndarray


def blueness(image: np.ndarray) -> np.ndarray:
    """``b - max(r, g)`` of an RGB image, float32, clipped at 0.

    Parameters
    ----------
    image : uint8 or uint16 array [H, W, 3], RGB order.
    """
    if image.dtype == np.uint8:  # exact in 8 bits: OpenCV's saturating subtraction clips at 0
        r, g, b = cv2.split(np.ascontiguousarray(image[..., :3]))
        return cv2.subtract(b, cv2.max(r, g)).astype(np.float32)
    im = image.astype(np.float32)
    if image.dtype == np.uint16:
        im /= 257.0
    return np.clip(im[..., 2] - np.maximum(im[..., 0], im[..., 1]), 0, None)


def _p999(s: np.ndarray, whole: bool = False) -> float:
    """``np.percentile(s, 99.9)`` (to float32 rounding); from a histogram when ``whole`` (values 0 to 255).

    The blueness of an 8-bit image takes those values: the two order
    statistics around the 99.9th percentile are read off the cumulative
    histogram instead of partitioning the image, and interpolated linearly
    between, as ``np.percentile``'s default method does. An empty map has no
    blueness: 0.
    """
    flat = s.ravel()
    if flat.size == 0:
        return 0.0
    if not whole:
        return float(np.percentile(flat, 99.9))
    cum = np.cumsum(np.bincount(flat.astype(np.uint8), minlength=256))
    i = (flat.size - 1) * (99.9 / 100)
    lo = int(np.floor(i))
    hi = min(lo + 1, flat.size - 1)
    a, b = (float(np.searchsorted(cum, k, side="right")) for k in (lo, hi))
    return a + (b - a) * (i - lo)


def detect_markers(
    image: np.ndarray,
    *,
    min_area_px: float = 4.0,
    max_dot_area_px: float = 400.0,
    max_dot_elongation: float = 2.5,
    max_dot_length_px: float | None = None,
    threshold: float | None = None,
    dot_peak: float | None = None,
    mask: np.ndarray | None = None,
) -> MarkerDetections:
    """Find point and contour markers in an RGB image.

    Parameters
    ----------
    image : array [H, W, 3]
        RGB, 8 or 16 bit.
    min_area_px : float
        Smaller components are noise.
    max_dot_area_px : float
        Larger components are contour lines.
    max_dot_elongation : float
        Ratio of the principal axes above which a component longer than
        ``max_dot_length_px`` is a line.
    max_dot_length_px : float, optional
        A component no longer than this (its major axis, 4 sigma) is a dot
        however elongated (a dot seen at a grazing angle is a thin ellipse of
        a few pixels), and never a line; none by default.
    threshold : float, optional
        Blueness a pixel needs to belong to a marker (8-bit units); by default
        half the 99.9th percentile of the image's blueness, at least 12.
    dot_peak : float, optional
        Blueness a dot's brightest pixel needs (none by default). Fainter
        short components are dropped: at a low ``threshold`` they are the
        broken ends of the painted lip line.
    mask : bool array [H, W], optional
        Where to look.

    Returns
    -------
    MarkerDetections

    Notes
    -----
    :func:`detect_faint_markers` sets two thresholds, as in hysteresis: the
    pixels of a marker are those above a low ``threshold`` (the faint parts of
    the lip line are found) while a dot must also peak above ``dot_peak``.
    """
    s = _masked_blueness(image, mask)
    if threshold is None:
        threshold = _strict_threshold(s, image)
    return _components(s, min_area_px=min_area_px, max_dot_area_px=max_dot_area_px,
                       max_dot_elongation=max_dot_elongation, max_dot_length_px=max_dot_length_px,
                       threshold=threshold, dot_peak=dot_peak)


def _components(s: np.ndarray, *, min_area_px: float, max_dot_area_px: float, max_dot_elongation: float,
                max_dot_length_px: float | None, threshold: float, dot_peak: float | None) -> MarkerDetections:
    """:func:`detect_markers` on a blueness map ``s`` (masked), its threshold decided."""
    binary = (s > threshold).view(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    dots, areas, contour = [], [], []
    floor = 0.25 * threshold
    kernel = np.ones((3, 3), np.uint8)
    for k in range(1, n):
        x0, y0, w, h, area = stats[k]
        if area < min_area_px:
            continue
        pad = 2
        xa, ya = max(x0 - pad, 0), max(y0 - pad, 0)
        xb, yb = min(x0 + w + pad, s.shape[1]), min(y0 + h + pad, s.shape[0])
        sub_lab = lab[ya:yb, xa:xb]
        own = sub_lab == k
        grown = cv2.dilate(own.view(np.uint8), kernel) > 0
        # keep other components out of this one's rim
        grown &= (sub_lab == 0) | own
        # weights: blueness above a low floor, so the centroid uses the anti-aliased rim too
        sub_s = s[ya:yb, xa:xb]
        gy, gx = np.nonzero(grown)
        wts = np.maximum(sub_s[gy, gx] - floor, 0.0).astype(np.float64)
        tot = wts.sum()
        cx, cy = (wts * gx).sum() / tot + xa, (wts * gy).sum() / tot + ya
        # np.cov's weighted covariance (aweights, one degree of freedom), its 2 x 2 eigenvalues in closed form
        a = wts + 1e-9
        v1 = a.sum()
        dx, dy = gx - (a * gx).sum() / v1, gy - (a * gy).sum() / v1
        fact = v1 - (a * a).sum() / v1
        cxx, cyy, cxy = (a * dx * dx).sum() / fact, (a * dy * dy).sum() / fact, (a * dx * dy).sum() / fact
        half, root = 0.5 * (cxx + cyy), np.hypot(0.5 * (cxx - cyy), cxy)
        ev = np.sqrt(np.maximum([half - root, half + root], 1e-9))
        short = max_dot_length_px is not None and 4.0 * ev[1] <= max_dot_length_px
        if area <= max_dot_area_px and (short or ev[1] / ev[0] <= max_dot_elongation):
            if dot_peak is None or sub_s[own].max() >= dot_peak:
                dots.append((cx, cy))
                areas.append(float(area))
        elif not short:
            ys, xs = np.nonzero(own)
            contour.append(np.c_[xs + xa, ys + ya].astype(np.float64))
    return MarkerDetections(
        dots=np.asarray(dots, np.float64).reshape(-1, 2),
        dot_areas=np.asarray(areas, np.float64),
        contour_pixels=np.concatenate(contour) if contour else np.zeros((0, 2)),
    )


def detect_faint_markers(image: np.ndarray, *, mask: np.ndarray | None = None) -> MarkerDetections:
    """:func:`detect_markers` tuned for faint paint: grazing dots and the lower lip outline.

    A pixel belongs to a marker above 0.2 x the 99.9th percentile of the
    image's blueness (at least 10), a dot must peak above 0.3 x (at least
    12), a component of 2 px is kept, and one no longer than 2% of the
    image's larger side is a dot however elongated. On the rendered
    480 x 384 colour views of the bench's take (seed 5, 6 frames, two
    cameras) this finds 319 of the 390 visible point markers (one false dot,
    on the lip line), against 268 (none false) with :func:`detect_markers`'
    defaults; the lip line's pixels grow from 1665 to 2114, all on it.
    """
    s = _masked_blueness(image, mask)
    return _components(s, **_faint_settings(s, image, mask))


def _masked_blueness(image: np.ndarray, mask) -> np.ndarray:
    """:func:`blueness`, 0 outside ``mask``."""
    s = blueness(image)
    return s if mask is None else np.where(mask, s, 0)


def _strict_threshold(s: np.ndarray, image: np.ndarray) -> float:
    """:func:`detect_markers`' default threshold: half the masked map's 99.9th percentile, at least 12."""
    return max(12.0, 0.5 * _p999(s, image.dtype == np.uint8))


def _strict_settings() -> dict:
    """:func:`detect_markers`' own defaults of the components' shape tests (its threshold aside)."""
    return {k: v for k, v in detect_markers.__kwdefaults__.items() if k not in ("threshold", "mask")}


def _faint_settings(s: np.ndarray, image: np.ndarray, mask) -> dict:
    """:func:`detect_faint_markers`' settings of the component pass, from the 99.9th percentile inside ``mask``."""
    p999 = _p999(s if mask is None else s[mask], image.dtype == np.uint8)
    return {**_strict_settings(), "min_area_px": 2.0, "max_dot_length_px": 0.02 * max(image.shape[:2]),
            "threshold": max(10.0, 0.2 * p999), "dot_peak": max(12.0, 0.3 * p999)}


def detect_take_markers(image: np.ndarray, *, mask: np.ndarray | None = None,
                        rim_px: float = 1.5) -> MarkerDetections:
    """The dots of :func:`detect_markers`, and its lip outline carried on where only the faint threshold sees it.

    The two passes share the blueness map. The
    dots are those of the strict threshold (:func:`detect_markers`' own, mask included), which the frame-to-frame tracking
    was tuned on (the faint pass's extra dots include pieces of the lip
    line). The outline is the strict pass's contour pixels and those of the
    faint pass (:func:`detect_faint_markers`' threshold) farther than
    ``rim_px`` from them: the painted line's continuation round the mouth
    corners and onto the lower lip, which the colour cameras see at a grazing
    angle, thin and broken. The faint pass's rim along the strict line is
    left out: it only widens the line, and with it the registered lips of
    the 640 x 512 demo take were worse than with the strict outline alone
    (docs/registration.md, "The lip outline round the corners").

    Parameters
    ----------
    image : array [H, W, 3]
        RGB, 8 or 16 bit.
    mask : bool array [H, W], optional
        Where to look.
    rim_px : float
        Faint outline pixels within this distance of a strict one are its rim, px.

    Returns
    -------
    MarkerDetections
        ``dots`` and ``dot_areas`` of the strict pass; ``contour_pixels``: the strict outline and its continuation.
    """
    s = _masked_blueness(image, mask)
    strict = _components(s, **_strict_settings(), threshold=_strict_threshold(s, image))
    faint = _components(s, **_faint_settings(s, image, mask))
    outline = strict.contour_pixels
    if len(faint.contour_pixels):
        xy = faint.contour_pixels.astype(np.int64)
        if len(outline):
            off = np.ones(s.shape, np.uint8)
            sxy = outline.astype(np.int64)
            off[sxy[:, 1], sxy[:, 0]] = 0
            dist = cv2.distanceTransform(off, cv2.DIST_L2, 5)  # to the nearest strict outline pixel
            xy = xy[dist[xy[:, 1], xy[:, 0]] > rim_px]
        outline = np.unique(np.concatenate([outline, xy.astype(np.float64)]), axis=0)
    return MarkerDetections(dots=strict.dots, dot_areas=strict.dot_areas, contour_pixels=outline)
