"""``lipcap bench disparity``: the photograph preset against a tuned StereoSGBM on real photographs.

The pair is the Middlebury 2014 Motorcycle pair that scikit-image ships
(``skimage.data.stereo_motorcycle()``, 741 x 500, quarter resolution, true
disparities 7-60 px, ``inf``/NaN where unknown). No second real pair with
ground truth is available offline, so the pair is split by columns: the
preset's and SGBM's settings were tuned on the figures of the left 60 % of
the columns only, and the right 40 % is held out (reported separately,
``motorcycle_heldout_right40``). Both matchers run on the whole pair; the
figures are over every pixel with a true disparity:

- ``bad2_all_pct``: pixels off by more than 2 px, holes counted as bad;
- ``epe_matched_px``: mean absolute error over the matched pixels;
- ``matched_pct``: pixels with a disparity.

``motorcycle_noise8`` and ``motorcycle_right_exposure`` score both matchers
on the pair with Gaussian noise (sigma 8 per channel) added to both views and
with the right view's exposure changed (0.7 times plus 10).

The baseline is OpenCV's StereoSGBM in 3-way mode with settings tuned on the
same tuning columns (:data:`SGBM_TUNED`, a coordinate search over block size,
P1, P2, uniqueness, speckle filter, disp12MaxDiff and preFilterCap; colour
input; the left border padded by the disparity range so that SGBM matches
the leftmost columns too). Both are timed in the same run, back to back.
"""

from __future__ import annotations

from lipcap.errors import LipcapError

import numpy as np

__all__ = ["SGBM_TUNED", "sgbm_tuned", "disparity_scores", "run_bench"]

#: StereoSGBM settings tuned for bad-2 (holes counted) on the tuning columns of the Motorcycle pair.
#: ``P1 = 8 * 3 * block**2``, ``P2 = 32 * 3 * block**2`` (colour, 3 channels), OpenCV's documented scaling.
SGBM_TUNED = {"block_size": 7, "p1_per_channel_block2": 8, "p2_per_channel_block2": 32, "uniqueness_ratio": 0,
              "speckle_window_size": 0, "speckle_range": 2, "disp12_max_diff": 4, "pre_filter_cap": 7,
              "mode": "3way", "colour": True, "pad_left": True}

TUNE_FRACTION = 0.6  # the left 60 % of the columns: tuning; the rest: held out


def sgbm_tuned(left, right, *, min_disparity: int, num_disparities: int, settings: dict = SGBM_TUNED):
    """``cv2.StereoSGBM`` (3-way) with the tuned settings.

    Parameters
    ----------
    left, right : uint8 [H, W, 3] or [H, W]
    min_disparity, num_disparities : int, keyword-only
        ``num_disparities`` is rounded up to a multiple of 16.
    settings : dict, keyword-only

    Returns
    -------
    float32 [H, W]
        Disparity, px; NaN where SGBM has none.
    """
    import cv2

    L, R = (np.ascontiguousarray(np.clip(a, 0, 255).astype(np.uint8)) for a in (left, right))
    if not settings["colour"] and L.ndim == 3:
        L, R = cv2.cvtColor(L, cv2.COLOR_RGB2GRAY), cv2.cvtColor(R, cv2.COLOR_RGB2GRAY)
    cn = L.shape[2] if L.ndim == 3 else 1
    n = int(np.ceil(max(1, num_disparities) / 16.0) * 16)
    b = int(settings["block_size"])
    mode = {"3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
            "hh": cv2.STEREO_SGBM_MODE_HH}[settings["mode"]]
    sgbm = cv2.StereoSGBM_create(
        minDisparity=int(min_disparity), numDisparities=n, blockSize=b,
        P1=int(settings["p1_per_channel_block2"]) * cn * b * b, P2=int(settings["p2_per_channel_block2"]) * cn * b * b,
        disp12MaxDiff=int(settings["disp12_max_diff"]), preFilterCap=int(settings["pre_filter_cap"]),
        uniquenessRatio=int(settings["uniqueness_ratio"]), speckleWindowSize=int(settings["speckle_window_size"]),
        speckleRange=int(settings["speckle_range"]), mode=mode)
    # SGBM leaves the leftmost min_disparity + n columns unmatched: pad them with the border
    pad = max(0, int(min_disparity) + n) if settings["pad_left"] else 0
    if pad:
        L, R = (cv2.copyMakeBorder(a, 0, 0, pad, 0, cv2.BORDER_REPLICATE) for a in (L, R))
    raw = sgbm.compute(L, R)[:, pad:]
    d = raw.astype(np.float32) / 16.0
    d[raw < int(min_disparity) * 16] = np.nan
    return d


def disparity_scores(disparity, truth, region=None) -> dict:
    """Bad-2 (holes counted as bad), mean end-point error over matched pixels and matched share.

    Parameters
    ----------
    disparity, truth : float [H, W]
        NaN (or inf) where none / unknown.
    region : bool [H, W], optional
        Pixels to score (default all with a true disparity).

    Returns
    -------
    dict
        ``bad2_all_pct``, ``epe_matched_px`` (None when nothing matched), ``matched_pct``.
    """
    d, t = np.asarray(disparity, np.float64), np.asarray(truth, np.float64)
    if d.shape != t.shape:
        raise ValueError(f"disparity {d.shape} and truth {t.shape} differ in shape")
    sel = np.isfinite(t) if region is None else np.isfinite(t) & np.asarray(region, bool)
    e = np.abs(d - t)[sel]
    m = np.isfinite(e)
    bad = ~m | (np.where(m, e, 0) > 2)
    return {"bad2_all_pct": float(100 * bad.mean()) if e.size else None,
            "epe_matched_px": float(e[m].mean()) if m.any() else None,
            "matched_pct": float(100 * m.mean()) if e.size else None}


def _timed(fn, repeats):
    """(result of the first call, median seconds of ``repeats`` calls)."""
    import time

    secs, out = [], None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        r = fn()
        secs.append(time.perf_counter() - t0)
        out = r if out is None else out
    return out, float(np.median(secs))


def run_bench(*, repeats: int = 1, options=None) -> dict:
    """Both matchers on the Motorcycle pair, timed back to back in this run.

    Parameters
    ----------
    repeats : int, keyword-only
        Timed runs of each matcher per pair (the median is reported).
    options : capture.photo.PhotoOptions, optional
        The preset's settings (default: its defaults).

    Returns
    -------
    dict
        Per pair (the whole pair, its tuning and held-out columns, the noisy
        pair and the exposure pair): ``bad2_all_pct``, ``epe_matched_px``,
        ``matched_pct``, ``seconds`` of census-sgm and the same under ``sgbm``.
    """
    try:
        from skimage import data  # the Middlebury pair ships with scikit-image (the test extra)
    except ImportError as e:
        raise LipcapError("lipcap bench disparity needs scikit-image (pip install scikit-image)") from e

    from capture.photo import PhotoOptions, match_photograph

    o = PhotoOptions() if options is None else options
    if not isinstance(o, PhotoOptions):
        raise TypeError(f"options must be a capture.photo.PhotoOptions, got {type(o).__name__}")
    L, R, truth = data.stereo_motorcycle()
    h, w = truth.shape
    d0, n = 0, 64  # the true disparities are 7.2-59.9 px
    tune = np.zeros((h, w), bool)
    tune[:, : int(TUNE_FRACTION * w)] = True
    match_photograph(L[:64, :128], R[:64, :128], min_disparity=0, num_disparities=16)  # compiled kernels loaded

    def both(a, b):
        ours = _timed(lambda: match_photograph(a, b, min_disparity=d0, num_disparities=n, options=o).disparity,
                      repeats)
        return ours, _timed(lambda: sgbm_tuned(a, b, min_disparity=d0, num_disparities=n), repeats)

    out = {"pair": "skimage.data.stereo_motorcycle (Middlebury 2014 Motorcycle, 741 x 500)",
           "method": "census-sgm", "disparities": [d0, d0 + n - 1],
           "tuning_columns": f"0..{int(TUNE_FRACTION * w) - 1}", "repeats": max(1, repeats),
           "photo_options": o.to_dict(), "sgbm_settings": dict(SGBM_TUNED)}
    (ours, t_ours), (base, t_base) = both(L, R)
    for key, region in (("motorcycle", None), ("motorcycle_tuning_left60", tune),
                        ("motorcycle_heldout_right40", ~tune)):
        out[key] = {**disparity_scores(ours, truth, region), "seconds": t_ours,
                    "sgbm": {**disparity_scores(base, truth, region), "seconds": t_base}}
    # the same pair made harder, both matchers as they are: Gaussian noise of sigma 8 per channel in
    # both views (seeded), and the right view at 0.7 times the exposure plus 10
    rng = np.random.default_rng(0)
    noisy = [np.rint(np.clip(a + rng.normal(0, 8, a.shape), 0, 255)).astype(np.uint8) for a in (L, R)]
    dim = np.rint(np.clip(0.7 * R.astype(np.float64) + 10, 0, 255)).astype(np.uint8)
    for key, (a, b) in (("motorcycle_noise8", noisy), ("motorcycle_right_exposure", (L, dim))):
        (ours, t_ours), (base, t_base) = both(a, b)
        out[key] = {**disparity_scores(ours, truth), "seconds": t_ours,
                    "sgbm": {**disparity_scores(base, truth), "seconds": t_base}}
    return out
