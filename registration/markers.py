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
    min_area_px: float = 4.0,
    max_dot_area_px: float = 400.0,
    max_dot_elongation: float = 2.5,
    threshold: float | None = None,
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
        Larger (or elongated) components are contour lines.
    max_dot_elongation : float
        Ratio of the principal axes above which a component is a line.
    threshold : float, optional
        Blueness threshold (8-bit units); by default half the 99.9th
        percentile of the image's blueness, at least 12.
    mask : bool array [H, W], optional
        Where to look.

    Returns
    -------
    MarkerDetections
    """
    s = blueness(image)
    if mask is not None:
        s = np.where(mask, s, 0)
    if threshold is None:
        threshold = max(12.0, 0.5 * float(np.percentile(s, 99.9)))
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
        if area <= max_dot_area_px and ev[1] / ev[0] <= max_dot_elongation:
            dots.append((cx, cy))
            areas.append(float(area))
        else:
            ys, xs = np.nonzero(sub_lab == k)
            contour.append(np.c_[xs + xa, ys + ya].astype(np.float64))
    return MarkerDetections(
        dots=np.asarray(dots, np.float64).reshape(-1, 2),
        dot_areas=np.asarray(areas, np.float64),
        contour_pixels=np.concatenate(contour) if contour else np.zeros((0, 2)),
    )
