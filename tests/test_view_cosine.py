"""``capture.triangulate.view_cosine`` against the analytic angle of planes seen from the camera."""

import numpy as np
import pytest

from capture.triangulate import view_cosine


def _plane_points(h, w, f, normal, through):
    """The point map [h, w, 3] of the plane ``normal . (X - through) = 0`` seen by a pinhole
    camera at the origin (focal ``f`` px, principal point at the image centre)."""
    xs, ys = np.meshgrid(np.arange(w) - w / 2, np.arange(h) - h / 2)
    rays = np.stack([xs / f, ys / f, np.ones_like(xs)], -1)
    t = (normal @ through) / (rays @ normal)
    return (rays * t[..., None]).astype(np.float32)


@pytest.mark.parametrize("normal", [(0.0, 0.0, 1.0), (0.6, 0.0, 0.8), (-0.3, 0.5, 0.81)])
@pytest.mark.parametrize("step", [1, 3])
def test_view_cosine_is_the_planes_angle_to_each_ray(normal, step):
    n = np.array(normal) / np.linalg.norm(normal)
    P = _plane_points(40, 60, 500.0, n, np.array([0.0, 0.0, 500.0]))
    P[20, 30] = np.nan  # a hole
    cos = view_cosine(P, step=step)
    rays = P / np.linalg.norm(P, axis=-1, keepdims=True)
    truth = np.abs(rays @ n)
    k = step
    inner = np.zeros(cos.shape, bool)
    inner[k:-k, k:-k] = True
    near_hole = np.zeros(cos.shape, bool)
    near_hole[20 - k: 21 + k, 30 - k: 31 + k] = True
    # a plane's central differences span it exactly: float32 rounding only
    ok = inner & ~near_hole
    assert np.abs(cos[ok] - truth[ok]).max() < 2e-4
    assert np.isnan(cos[~inner]).all()  # its neighbours beyond the image
    # the hole itself and the pixels whose differences reach it
    assert np.isnan(cos[20, 30]) and np.isnan(cos[20, 30 + k]) and np.isnan(cos[20 + k, 30])


def test_view_cosine_of_a_flat_neighbourhood_is_nan():
    P = np.zeros((10, 10, 3), np.float32)
    P[..., 2] = 500  # every point the same: no normal
    assert np.isnan(view_cosine(P, step=1)).all()


@pytest.mark.parametrize("step", [0, -1])
def test_view_cosine_refuses_a_step_below_one(step):
    with pytest.raises(ValueError, match="step"):
        view_cosine(np.zeros((10, 10, 3), np.float32), step=step)
