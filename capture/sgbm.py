"""OpenCV's semi-global block matcher, the baseline the speckle matcher is measured against.

:func:`sgbm_disparity` runs ``cv2.StereoSGBM`` with the parameters OpenCV
documents in its stereo sample (``samples/cpp/stereo_match.cpp``):
``P1 = 8 * cn * blockSize**2``, ``P2 = 32 * cn * blockSize**2``,
``preFilterCap = 63``, ``uniquenessRatio = 10``, ``speckleWindowSize = 100``,
``speckleRange = 32``, ``disp12MaxDiff = 1``, full-scale SGBM mode. Its
sub-pixel estimate is the parabola on the cost (1/16 px steps), which
pixel-locks.

References
----------
Hirschmüller, H. (2008). Stereo processing by semiglobal matching and
mutual information. IEEE TPAMI 30(2), 328-341.
"""

from __future__ import annotations

import numpy as np

__all__ = ["sgbm_disparity"]


def sgbm_disparity(left, right, *, min_disparity: int, num_disparities: int, block_size: int = 5):
    """Disparity of a rectified pair by ``cv2.StereoSGBM`` (documented parameters).

    Parameters
    ----------
    left, right : uint8 or float arrays [H, W] (or [H, W, 3])
    min_disparity, num_disparities : int, keyword-only
        ``num_disparities`` is rounded up to a multiple of 16 as OpenCV needs.
    block_size : int, keyword-only
        Odd matching block size (OpenCV suggests 3..11).

    Returns
    -------
    float32 [H, W]
        Disparity in pixels, NaN where SGBM found no valid match.
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    def u8(a):
        a = np.asarray(a)
        if a.ndim == 3:
            a = cv2.cvtColor(a.astype(np.uint8) if a.dtype == np.uint8 else np.clip(a, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY)
        if a.dtype != np.uint8:
            a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
        return a

    L, R = u8(left), u8(right)
    n = int(np.ceil(max(1, num_disparities) / 16.0) * 16)
    cn = 1
    sgbm = cv2.StereoSGBM_create(
        minDisparity=int(min_disparity), numDisparities=n, blockSize=int(block_size),
        P1=8 * cn * block_size**2, P2=32 * cn * block_size**2, disp12MaxDiff=1, preFilterCap=63,
        uniquenessRatio=10, speckleWindowSize=100, speckleRange=32, mode=cv2.STEREO_SGBM_MODE_SGBM,
    )
    raw = sgbm.compute(L, R)
    d = raw.astype(np.float32) / 16.0
    d[raw < (int(min_disparity) * 16)] = np.nan  # OpenCV marks invalid as (minDisparity - 1) * 16
    return d
