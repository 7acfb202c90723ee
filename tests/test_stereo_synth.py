"""Synthetic rectified speckle pairs with an exactly known disparity field (``scenes.synthetic_pair``).

The texture is a jittered grid of Gaussian dots, evaluated analytically at
any real-valued position, so the right image is the left texture displaced
by an exact sub-pixel disparity (no resampling of a pixel image). The two
images differ in gain, offset, blur and noise, as two real cameras do.
The tests in this file check the generator itself.
"""

from __future__ import annotations

import numpy as np

from scenes import DotTexture, synthetic_pair


def test_synthetic_pair_is_exactly_displaced():
    """With no camera differences the right image is the texture at x - d."""
    d = np.full((20, 60), 7.25)
    tex = DotTexture(seed=3)
    L, R = synthetic_pair(d, seed=3, gains=(200.0, 200.0), offsets=(0.0, 0.0), blurs=(0.0, 0.0), noise=0.0)
    yy, xx = np.mgrid[0:20, 0:60].astype(float)
    expect = np.clip(np.rint(200 * tex(xx + 7.25, yy)), 0, 255)
    assert np.abs(R.astype(float) - expect).max() <= 1.0
    assert L.std() > 20  # textured
