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

__all__ = ["MarkerDetections", "blueness", "detect_markers"]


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
    im = image.astype(np.float32)
    if image.dtype == np.uint16:
        im /= 257.0
    return np.clip(im[..., 2] - np.maximum(im[..., 0], im[..., 1]), 0, None)


def detect_markers(
    image: np.ndarray,
    *,
    min_area_px: float = 2.0,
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
        however elongated: a dot seen at a grazing angle is a thin ellipse of
        a few pixels. By default 2% of the image's larger side.
    threshold : float, optional
        Blueness a pixel needs to belong to a marker (8-bit units); by default
        0.2 x the 99.9th percentile of the image's blueness, at least 10: low
        enough for the faint lower lip outline and grazing dots.
    dot_peak : float, optional
        Blueness a dot's brightest pixel needs; by default 0.3 x the 99.9th
        percentile, at least 12. Fainter short components are dropped: at the
        low ``threshold`` they are the broken ends of the painted lip line.
    mask : bool array [H, W], optional
        Where to look.

    Returns
    -------
    MarkerDetections

    Notes
    -----
    Two thresholds, as in hysteresis: the pixels of a marker are those above
    ``threshold`` (so a dot's centroid uses its faint rim and the faint parts
    of the lip line are found), while a dot must also peak above
    ``dot_peak``. On the rendered 480 x 384 colour views of the bench's take
    (seed 5, 6 frames, two cameras) this finds 327 of the 390 visible point
    markers with no false dot, against 268 with one threshold at half the
    99.9th percentile.
    """
    s = blueness(image)
    if mask is not None:
        s = np.where(mask, s, 0)
    p999 = float(np.percentile(s, 99.9))
    if threshold is None:
        threshold = max(10.0, 0.2 * p999)
    if dot_peak is None:
        dot_peak = max(12.0, 0.3 * p999)
    if max_dot_length_px is None:
        max_dot_length_px = 0.02 * max(s.shape)
    binary = (s > threshold).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    dots, areas, contour = [], [], []
    # weights: blueness above a low floor, so the centroid uses the anti-aliased rim too
    w_img = np.clip(s - 0.25 * threshold, 0, None)
    for k in range(1, n):
        x0, y0, w, h, area = stats[k]
        if area < min_area_px:
            continue
        pad = 2
        xa, ya = max(x0 - pad, 0), max(y0 - pad, 0)
        xb, yb = min(x0 + w + pad, s.shape[1]), min(y0 + h + pad, s.shape[0])
        sub_lab = lab[ya:yb, xa:xb]
        grown = cv2.dilate((sub_lab == k).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        # keep other components out of this one's rim
        grown &= (sub_lab == 0) | (sub_lab == k)
        wts = w_img[ya:yb, xa:xb] * grown
        yy, xx = np.mgrid[ya:yb, xa:xb]
        tot = wts.sum()
        cx, cy = (wts * xx).sum() / tot, (wts * yy).sum() / tot
        cov = np.cov(np.stack([xx[grown], yy[grown]]), aweights=wts[grown] + 1e-9)
        ev = np.sqrt(np.maximum(np.linalg.eigvalsh(cov), 1e-9))
        short = 4.0 * ev[1] <= max_dot_length_px
        if area <= max_dot_area_px and (short or ev[1] / ev[0] <= max_dot_elongation):
            if s[ya:yb, xa:xb][sub_lab == k].max() >= dot_peak:
                dots.append((cx, cy))
                areas.append(float(area))
        elif not short:
            ys, xs = np.nonzero(sub_lab == k)
            contour.append(np.c_[xs + xa, ys + ya].astype(np.float64))
    return MarkerDetections(
        dots=np.asarray(dots, np.float64).reshape(-1, 2),
        dot_areas=np.asarray(areas, np.float64),
        contour_pixels=np.concatenate(contour) if contour else np.zeros((0, 2)),
    )
