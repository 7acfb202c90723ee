"""The mouth's opening in a colour camera, and the stereo matches that bridge it.

Both pods' baselines run along the image rows, and so does the opening between
the lips: a matching window there is dominated by the lips' speckle, and the
pixels of the opening are matched at the lips' depth, 10 to 45 mm in front of
the mouth's inside (docs/reconstruction.md, "The lips' opening seen in colour").
No IR test tells them apart. A pod's colour camera does: the lips are redder
than the skin and than what lies between them, so the opening is the non-lip
region the lips enclose. A match whose point that camera sees in the opening,
at about the lips' own depth there, lies in the air between the lips.

The lips are told by their pseudo-hue ``R / (R + G)``, a common feature for
segmenting lips from skin, split from the skin by a three-class Otsu threshold
unless one is given. The morphology, the regions and the projection are
OpenCV's; the threshold's search, the depth test and one fused pass over the
disparity map are written here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["MouthView", "disparity_outliers", "judge_camera_points", "mouth_view", "opening_box", "opening_outliers",
           "pod_colour_camera", "pseudo_hue", "three_class_otsu"]

#: Pixels darker than this (sum of the three channels, 8-bit scale) are background, not face.
_DARK = 60.0
#: Fewest pixels of lip (both lips together) for an opening to be looked for.
_MIN_LIP_PX = 50
#: How far the lips' mean pseudo-hue must stand above the skin's, in the skin's standard deviations,
#: for the automatic threshold to be trusted: 8.8 to 9.6 on the sample rigs' renders, 3.7 on a face
#: of skin alone with sensor noise (the upper Otsu class is then the tail of the skin's spread).
_MIN_LIP_CONTRAST = 6.0


@dataclass(frozen=True)
class MouthView:
    """A colour camera's view of the mouth in one frame.

    Attributes
    ----------
    hue : float32 [H, W]
        Pseudo-hue ``R / (R + G)`` (:func:`pseudo_hue`).
    lips : bool [H, W]
        The lips (at most the two largest regions above ``threshold``).
    opening : bool [H, W]
        What the lips enclose that is not lip and has lip above and below it:
        the mouth's opening.
    threshold : float
        The pseudo-hue above which a pixel is lip.
    """

    hue: np.ndarray
    lips: np.ndarray
    opening: np.ndarray
    threshold: float


def pseudo_hue(image) -> np.ndarray:
    """``R / (R + G)`` per pixel of a BGR image (OpenCV's order), float32; 0 where ``R + G`` is 0."""
    im = np.asarray(image)
    if im.ndim != 3 or im.shape[2] < 3:
        raise ValueError(f"a colour image [H, W, 3] is needed, got shape {im.shape}")
    g = im[..., 1].astype(np.float32)
    r = im[..., 2].astype(np.float32)
    s = r + g
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s > 0, r / s, 0.0).astype(np.float32)


def _face(image) -> np.ndarray:
    """Pixels bright enough to be face (the sum of the channels on the 8-bit scale above ``_DARK``)."""
    im = np.asarray(image)
    if im.dtype == np.uint8:
        total = im[..., 0].astype(np.uint16) + im[..., 1] + im[..., 2]
        return total > _DARK
    scale = 1.0 / 257.0 if im.dtype == np.uint16 else 1.0  # the 8-bit scale
    return im[..., :3].astype(np.float32).sum(axis=2) * np.float32(scale) > _DARK


#: 4-connected neighbourhood, as SciPy's default structuring element.
_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


def three_class_otsu(values, *, bins: int = 256) -> tuple[float, float]:
    """The two thresholds that split ``values`` into three classes of greatest between-class variance.

    Otsu's criterion searched over every pair of bin boundaries of a
    ``bins``-bin histogram; the thresholds are bin centres, as
    scikit-image's ``threshold_multiotsu`` gives them. lipcap's runtime does
    not depend on scikit-image (its tests use it as the independent
    reference, this function among what they check), so the short search is
    written here.
    """
    v = np.asarray(values, np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0 or np.ptp(v) <= 0:
        raise ValueError("three_class_otsu needs values that are not all equal")
    counts, edges = np.histogram(v, bins=bins)
    centres = (edges[:-1] + edges[1:]) / 2
    w = np.cumsum(counts, dtype=np.float64)  # weight of the bins up to each one
    m = np.cumsum(counts * centres)  # their first moment
    wt, mt = w[-1], m[-1]
    i, j = np.triu_indices(bins - 1, k=1)  # class 0: bins <= i, class 1: i < bins <= j, class 2: the rest
    w0, m0 = w[i], m[i]
    w1, m1 = w[j] - w[i], m[j] - m[i]
    w2, m2 = wt - w[j], mt - m[j]
    with np.errstate(divide="ignore", invalid="ignore"):
        score = np.where(w0 > 0, m0**2 / w0, 0) + np.where(w1 > 0, m1**2 / w1, 0) + np.where(w2 > 0, m2**2 / w2, 0)
    k = int(np.argmax(score))
    return float(centres[i[k]]), float(centres[j[k]])


def mouth_view(image, *, lip_hue: float | None = None) -> MouthView | None:
    """Find the lips and the opening between them in one colour image.

    Parameters
    ----------
    image : array [H, W, 3]
        BGR, uint8 or uint16 (:func:`lipcap.frames.read_frame`).
    lip_hue : float, optional
        Pseudo-hue above which a pixel is lip. By default the upper of the
        three-class Otsu thresholds of the face's pixels
        (:func:`three_class_otsu`): lips, skin and the painted markers, or
        shadow, below them.

    Returns
    -------
    MouthView or None
        None where too few pixels are lip to look for an opening, or (with
        the automatic threshold) where no class of pixels stands apart from
        the skin as lips do (``_MIN_LIP_CONTRAST``). 16-bit images are taken
        on the 8-bit scale (value / 257), as the IR frames are: 12-bit data
        in 16-bit files look dark, and no face is found.
    """
    import cv2

    hue = pseudo_hue(image)
    face = _face(image)
    if lip_hue is None:
        v = hue[face]
        if v.size < 3 * _MIN_LIP_PX or np.ptp(v) <= 0:
            return None
        low, lip_hue = three_class_otsu(v)
        skin, lip = v[(v > low) & (v <= lip_hue)], v[v > lip_hue]
        if skin.size < 2 or lip.size < _MIN_LIP_PX or lip.mean() - skin.mean() < _MIN_LIP_CONTRAST * skin.std():
            return None  # no class of pixels stands apart from the skin as lips do
    # single pixels of sensor noise are not lip (an opening with the 4-neighbourhood; the mask's
    # border is padded with background, as SciPy's binary_opening pads it)
    cand = np.pad(((hue > lip_hue) & face).astype(np.uint8), 1)
    cand = cv2.dilate(cv2.erode(cand, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0), _CROSS)[1:-1, 1:-1]
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=4)
    if n < 2:
        return None
    order = 1 + np.argsort(stats[1:, cv2.CC_STAT_AREA], kind="stable")[::-1][:2]  # the two lips (or one, meeting)
    if stats[order, cv2.CC_STAT_AREA].sum() < _MIN_LIP_PX:
        return None
    keep = np.isin(labels, order)
    # the region between the lips, in the box around them: closing (3 steps of the 4-neighbourhood)
    # joins the lips where they meet at the corners; what the closed lips enclose is filled (lips cut
    # by the image's border enclose what lies between them and the border too)
    x0 = int(stats[order, cv2.CC_STAT_LEFT].min())
    y0 = int(stats[order, cv2.CC_STAT_TOP].min())
    x1 = int((stats[order, cv2.CC_STAT_LEFT] + stats[order, cv2.CC_STAT_WIDTH]).max())
    y1 = int((stats[order, cv2.CC_STAT_TOP] + stats[order, cv2.CC_STAT_HEIGHT]).max())
    pad = 4  # the closing reaches 3 px beyond the lips
    box = np.zeros((y1 - y0 + 2 * pad, x1 - x0 + 2 * pad), np.uint8)
    box[pad:-pad, pad:-pad] = keep[y0:y1, x0:x1]
    closed = cv2.erode(cv2.dilate(box, _CROSS, iterations=3), _CROSS, iterations=3)
    outside = closed.copy()
    cv2.floodFill(outside, np.zeros((outside.shape[0] + 2, outside.shape[1] + 2), np.uint8), (0, 0), 2)
    lips = keep[y0:y1, x0:x1]
    # only what has lip above and below it in its column: the closing also fills notches of the lips'
    # outer edge (a cupid's bow), which are skin (the face is upright in the colour cameras)
    between = np.maximum.accumulate(lips, axis=0) & np.maximum.accumulate(lips[::-1], axis=0)[::-1]
    opening = np.zeros_like(keep)
    opening[y0:y1, x0:x1] = (outside[pad:-pad, pad:-pad] != 2) & ~lips & between
    return MouthView(hue=hue, lips=keep, opening=opening, threshold=float(lip_hue))


def pod_colour_camera(rig, pair) -> str | None:
    """The colour camera of a pair's pod, or None.

    The rig's ``colour`` camera nearest the pair's centre, if the pair is
    also the one of ``rig.pairs`` nearest that camera: a pod without a colour
    camera of its own is not given another pod's.
    """
    def centre(p):
        return (rig[p[0]].centre + rig[p[1]].centre) / 2

    colour = [c for c in rig.cameras if rig[c].kind == "colour"]
    if not colour:
        return None
    mid = centre(pair)
    c = min(colour, key=lambda c: float(np.linalg.norm(rig[c].centre - mid)))
    nearest = min(rig.pairs, key=lambda p: float(np.linalg.norm(rig[c].centre - centre(p))))
    return c if tuple(nearest) == tuple(pair) else None


def opening_box(camera, view: MouthView, *, window_px: int = 9):
    """Where points can matter to the opening check: the box around the opening, widened by half the window.

    Returns
    -------
    tuple or None
        ``(pixels, normalised)``: the box ``(x0, y0, x1, y1)`` in the
        colour image (inclusive) and ``(lo, hi)``, the bounds of its
        undistorted normalised coordinates (``x / z``, ``y / z`` in the
        camera frame; its edges undistorted, 2 px added), for a cheap
        first selection of the points; None without an opening.
    """
    _check_window(window_px)
    if not view.opening.any():
        return None
    h, w = view.opening.shape
    r = int(window_px) // 2
    ys, xs = np.nonzero(view.opening)
    x0, x1 = max(int(xs.min()) - r - 1, 0), min(int(xs.max()) + r + 1, w - 1)
    y0, y1 = max(int(ys.min()) - r - 1, 0), min(int(ys.max()) + r + 1, h - 1)
    t = np.linspace(0.0, 1.0, 33)
    edge = np.concatenate([np.column_stack([x0 + (x1 - x0) * t, np.full_like(t, y0)]),
                           np.column_stack([x0 + (x1 - x0) * t, np.full_like(t, y1)]),
                           np.column_stack([np.full_like(t, x0), y0 + (y1 - y0) * t]),
                           np.column_stack([np.full_like(t, x1), y0 + (y1 - y0) * t])])
    ne = camera.undistort(edge)
    slack = 2.0 / np.array([camera.K[0, 0], camera.K[1, 1]])
    return (x0, y0, x1, y1), (ne.min(axis=0) - slack, ne.max(axis=0) + slack)


def _check_window(window_px):
    if isinstance(window_px, bool) or int(window_px) != window_px or window_px < 1 or window_px % 2 == 0:
        raise ValueError(f"window_px must be an odd whole number of at least 1, not {window_px!r}")


def opening_outliers(points, camera, view: MouthView, *, depth_mm: float, window_px: int = 9) -> np.ndarray:
    """Which points a colour camera sees in the mouth's opening at about the lips' depth.

    Parameters
    ----------
    points : float [N, 3]
        Matched surface points in the rig frame (mm); NaN rows are never outliers.
    camera : lipcap.rigfile.Camera
        The colour camera ``view`` was found in.
    view : MouthView
    depth_mm : float
        A point in the opening whose depth in ``camera`` is less than this
        behind the lips' (the mean depth of the points seen on lip pixels
        within ``window_px``) is an outlier. The mouth's inside lies 10 mm
        and more behind the lips; points that far behind are kept.
    window_px : int
        Side of the square over which the lips' depth is averaged.

    Returns
    -------
    bool [N]
        True for a point in the opening: its nearest pixel is in
        ``view.opening`` and the pseudo-hue interpolated at its projection is
        below ``view.threshold``, so that a lip point that projects beside the
        lips' edge is not taken for one.
    """
    X = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.zeros(len(X), bool)
    box = opening_box(camera, view, window_px=window_px)
    if box is None:
        return out
    (lo, hi) = box[1]
    C = (X - camera.centre) @ camera.R.T  # camera frame; NaN rows fail every comparison below
    with np.errstate(divide="ignore", invalid="ignore"):
        nx, ny = C[:, 0] / C[:, 2], C[:, 1] / C[:, 2]
        near = (C[:, 2] > 0) & (nx >= lo[0]) & (nx <= hi[0]) & (ny >= lo[1]) & (ny <= hi[1])
    idx = np.nonzero(near)[0]
    out[idx] = judge_camera_points(C[idx], camera, view, box[0], depth_mm=depth_mm, window_px=window_px)
    return out


def judge_camera_points(C, camera, view: MouthView, box, *, depth_mm: float, window_px: int = 9) -> np.ndarray:
    """:func:`opening_outliers` of points already in the colour camera's frame ``C`` [N, 3] (z > 0).

    ``box`` is the pixel box of :func:`opening_box`; the lips' depth is
    averaged over the points given, so every point that projects into the box
    must be among them (the normalised bounds of :func:`opening_box` select
    them, short of a lens distorted so strongly that points beyond its fold
    radius fold back into the image).
    """
    _check_window(window_px)
    import cv2

    C = np.asarray(C, np.float64).reshape(-1, 3)
    out = np.zeros(len(C), bool)
    if not len(C):
        return out
    x0, y0, x1, y1 = box
    uv, _ = cv2.projectPoints(C, np.zeros(3), np.zeros(3), camera.K, camera.dist)
    uv = uv.reshape(-1, 2)
    u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    inside = np.nonzero((u >= x0) & (v >= y0) & (u <= x1) & (v <= y1))[0]
    if not len(inside):
        return out
    z = C[inside, 2]
    bh, bw = y1 - y0 + 1, x1 - x0 + 1
    lin = (v[inside] - y0) * bw + (u[inside] - x0)
    in_opening = view.opening[y0:y1 + 1, x0:x1 + 1].ravel()[lin]
    if not in_opening.any():
        return out
    # the lips' depth around each pixel: the mean camera depth of the points seen on lip pixels
    on_lip = view.lips[y0:y1 + 1, x0:x1 + 1].ravel()[lin]
    num = np.bincount(lin[on_lip], weights=z[on_lip], minlength=bh * bw).reshape(bh, bw).astype(np.float32)
    den = np.bincount(lin[on_lip], minlength=bh * bw).reshape(bh, bw).astype(np.float32)
    k = (int(window_px), int(window_px))
    num = cv2.boxFilter(num, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    den = cv2.boxFilter(den, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    sel = np.nonzero(in_opening)[0]
    n_lip = den.ravel()[lin[sel]]
    with np.errstate(divide="ignore", invalid="ignore"):
        lip_z = np.where(n_lip > 0.5, num.ravel()[lin[sel]] / n_lip, np.nan)
    m = uv[inside[sel]].astype(np.float32)
    hue = cv2.remap(view.hue, m[:, :1].copy(), m[:, 1:].copy(), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE).ravel()
    with np.errstate(invalid="ignore"):
        bad = (hue < view.threshold) & (z[sel] - lip_z < depth_mm)
    out[inside[sel[bad]]] = True
    return out


@numba.njit(cache=True, nogil=True)
def _points_near(d, q, M, o, lo0, lo1, hi0, hi1):  # pragma: no cover - compiled
    """The matched pixels of a disparity map whose point a camera sees within normalised bounds.

    Hand-written because it fuses what would be a dozen image-sized arrays:
    each pixel's point (``Q`` of the rectification: ``q`` = Q00, Q03, Q11,
    Q13, Q23, Q32, Q33) taken to the camera's frame (``p @ M + o``) and
    tested. Returns the flat indices into ``d`` and the points [N, 3].
    """
    h, w = d.shape
    idx = np.empty(h * w, np.int64)
    pts = np.empty((h * w, 3), np.float64)
    n = 0
    for y in range(h):
        for x in range(w):
            dv = d[y, x]
            if not np.isfinite(dv):
                continue
            W = q[5] * dv + q[6]
            if W <= 0:
                continue
            px = (q[0] * x + q[1]) / W
            py = (q[2] * y + q[3]) / W
            pz = q[4] / W
            cx = px * M[0, 0] + py * M[1, 0] + pz * M[2, 0] + o[0]
            cy = px * M[0, 1] + py * M[1, 1] + pz * M[2, 1] + o[1]
            cz = px * M[0, 2] + py * M[1, 2] + pz * M[2, 2] + o[2]
            if cz <= 0:
                continue
            nx, ny = cx / cz, cy / cz
            if lo0 <= nx <= hi0 and lo1 <= ny <= hi1:
                idx[n] = y * w + x
                pts[n, 0], pts[n, 1], pts[n, 2] = cx, cy, cz
                n += 1
    return idx[:n], pts[:n]


def disparity_outliers(disparity, rect, camera, view: MouthView, *, depth_mm: float, window_px: int = 9):
    """:func:`opening_outliers` of a rectified disparity map's matched pixels: bool [H, W].

    Parameters
    ----------
    disparity : float32 [H, W]
        Rectified disparities (NaN: no match) of ``rect``
        (:class:`capture.rectify.Rectification`).
    rect, camera, view, depth_mm, window_px
        As :func:`opening_outliers`; the points are triangulated through ``rect.Q``.
    """
    out = np.zeros(np.shape(disparity), bool)
    box = opening_box(camera, view, window_px=window_px)
    if box is None:
        return out
    (lo, hi) = box[1]
    Q = np.asarray(rect.Q, np.float64)
    q = np.array([Q[0, 0], Q[0, 3], Q[1, 1], Q[1, 3], Q[2, 3], Q[3, 2], Q[3, 3]])
    # rectified frame -> rig (an affine map) -> the colour camera's frame, as p @ M + o
    b = rect.rect_to_rig(np.zeros(3))
    A = rect.rect_to_rig(np.eye(3)) - b
    M = A @ camera.R.T
    o = (b - camera.centre) @ camera.R.T
    d = np.ascontiguousarray(disparity, np.float32)
    idx, C = _points_near(d, q, M, o, lo[0], lo[1], hi[0], hi[1])
    bad = judge_camera_points(C, camera, view, box[0], depth_mm=depth_mm, window_px=window_px)
    out.ravel()[idx[bad]] = True
    return out
