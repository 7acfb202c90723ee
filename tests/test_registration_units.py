"""Marker detection, tracking and dense registration against known truth."""

import cv2
import numpy as np
import open3d as o3d
import pytest

from registration.dense import Landmarks, register_to_surface
from registration.markers import detect_markers
from registration.track import track_markers

SS = 8  # supersampling of the drawn test images


def _draw(centres, size=(400, 500), radius_px=1.6, line=True):
    H, W = size
    big = np.empty((H * SS, W * SS, 3), np.uint8)
    big[:] = (205, 150, 120)  # skin-like RGB
    for x, y in centres:
        cv2.circle(big, (int(round((x + 0.5) * SS - 0.5)), int(round((y + 0.5) * SS - 0.5))),
                   int(radius_px * SS), (40, 60, 165), -1, lineType=cv2.LINE_8)
    if line:
        cv2.line(big, (100 * SS, 350 * SS), (400 * SS, 362 * SS), (40, 60, 165), int(1.5 * SS))
    return cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)


def test_dot_centroids_are_subpixel_accurate_and_lines_are_not_dots():
    rng = np.random.default_rng(0)
    centres = rng.uniform(30, (470, 320), (25, 2))
    centres = centres[np.min(np.linalg.norm(centres[:, None] - centres[None] + np.eye(25)[..., None] * 99, axis=2), 1) > 10]
    im = _draw(centres)
    d = detect_markers(im)
    assert len(d.dots) == len(centres)
    nearest = np.linalg.norm(d.dots[:, None] - centres[None], axis=2).min(1)
    # the drawing itself is quantised to 1/8 px, so 0.1 px is the resolution of this truth
    assert nearest.max() < 0.15, nearest.max()
    assert len(d.contour_pixels) > 300  # the painted line is reported as contour, not as dots
    assert np.all(np.abs(d.contour_pixels[:, 1] - (356 + (d.contour_pixels[:, 0] - 250) * 12 / 300)) < 3)


def test_tracking_keeps_identities_through_motion_and_occlusion():
    rng = np.random.default_rng(1)
    M, F = 30, 40
    base = np.stack(np.meshgrid(np.linspace(60, 440, 6), np.linspace(60, 300, 5)), -1).reshape(-1, 2)
    t = np.arange(F)[:, None, None]
    truth = base[None] + 25 * np.sin(t / 6 + base[None, :, :1] / 80) * np.array([0.6, 1.0])
    dets = []
    for f in range(F):
        keep = rng.random(M) > 0.1  # 10% of markers missed in each frame
        d = truth[f][keep] + rng.normal(0, 0.2, (keep.sum(), 2))
        dets.append(rng.permutation(d))
    tracked = track_markers(dets, truth[0] + rng.normal(0, 1.5, (M, 2)))
    err = np.linalg.norm(tracked - truth, axis=2)
    found = np.isfinite(err)
    assert found.mean() > 0.85
    assert err[found].max() < 1.5  # no identity swap: a swap would be >= the 60 px grid spacing


@pytest.fixture(scope="module")
def deformed_sphere():
    m = o3d.geometry.TriangleMesh.create_sphere(radius=60, resolution=30)
    V, F = np.asarray(m.vertices), np.asarray(m.triangles)
    a = np.radians(6)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    bump = 8 * np.exp(-((V[:, 0] - 30) ** 2 + V[:, 1] ** 2) / 400)[:, None] * V / 60
    T = (V + bump) @ R.T + [2.0, 1.0, -1.0]
    # deterministic area-uniform sampling of the true surface, with its triangle normals
    rng = np.random.default_rng(3)
    tv = T[F]
    cr = np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0])
    area = np.linalg.norm(cr, axis=1)
    k = rng.choice(len(F), 80000, p=area / area.sum())
    b = rng.dirichlet([1, 1, 1], 80000)
    P = np.einsum("nk,nkj->nj", b, tv[k])
    return V, F, T, P, cr[k] / area[k, None]


def test_dense_registration_recovers_true_vertices_with_markers(deformed_sphere):
    V, F, T, P, N = deformed_sphere
    rng = np.random.default_rng(0)
    tri = rng.integers(0, len(F), 40)
    bc = rng.dirichlet([1, 1, 1], 40)
    lm = Landmarks(tri, bc, np.einsum("mk,mkj->mj", bc, T[F[tri]]))
    X, info = register_to_surface(V, F, P, N, landmarks=lm, max_distance_mm=10)
    rms = np.sqrt(np.mean(np.sum((X - T) ** 2, 1)))
    before = np.sqrt(np.mean(np.sum((V - T) ** 2, 1)))
    assert before > 4.0
    assert rms < 0.6, rms  # measured 0.42 mm; the target is a point sampling with ~0.8 mm spacing
    assert info["landmark_rms_mm"] < 0.2


def test_markers_are_what_pins_the_tangential_slide(deformed_sphere):
    V, F, T, P, N = deformed_sphere
    X, _ = register_to_surface(V, F, P, N, max_distance_mm=10)
    rms = np.sqrt(np.mean(np.sum((X - T) ** 2, 1)))
    assert rms > 1.0  # without landmarks the rotation about the sphere is unobservable


def test_faint_grazing_dots_are_found_by_the_two_threshold_detector_and_not_by_the_default():
    from registration.markers import detect_faint_markers

    H, W = 400, 500
    big = np.empty((H * SS, W * SS, 3), np.uint8)
    big[:] = (205, 150, 120)
    strong = [(100.0, 100.0), (200.0, 100.0), (300.0, 100.0)]
    faint = [(100.0, 250.0), (200.0, 250.0), (300.0, 250.0)]  # thin ellipses, paint half-covering the skin
    for x, y in strong:
        cv2.circle(big, (int((x + 0.5) * SS - 0.5), int((y + 0.5) * SS - 0.5)), int(2.5 * SS), (40, 60, 165), -1)
    for x, y in faint:
        cv2.ellipse(big, (int((x + 0.5) * SS - 0.5), int((y + 0.5) * SS - 0.5)), (int(2.5 * SS), int(0.9 * SS)), 0, 0, 360, (90, 90, 170), -1)
    cv2.line(big, (100 * SS, 350 * SS), (400 * SS, 352 * SS), (40, 60, 165), int(1.5 * SS))
    im = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
    truth = np.array(strong + faint)
    got = detect_faint_markers(im).dots
    assert len(got) == 6
    assert np.linalg.norm(got[:, None] - truth[None], axis=2).min(0).max() < 0.3
    assert len(detect_markers(im).dots) < 6  # the single threshold misses the faint ones


def test_the_scene_of_the_triangles_under_the_rays_hits_what_the_whole_surface_does():
    """ray_scene against Open3D's scene of the whole surface: a wavy, finely meshed sheet seen
    through a distorted lens, rays through markers, random pixels and pixels off the surface."""
    from lipcap.rigfile import Camera
    from registration.take import _scene, lift_to_surface, ray_scene

    n = 300
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    X = np.c_[(xx.ravel() - n / 2) * 0.4, (yy.ravel() - n / 2) * 0.4,
              400 + 6 * np.sin(xx.ravel() / 9) * np.cos(yy.ravel() / 13)]
    i = (yy[:-1, :-1] * n + xx[:-1, :-1]).ravel().astype(np.int64)
    F = np.r_[np.c_[i, i + n, i + 1], np.c_[i + 1, i + n, i + n + 1]]
    # and in front of part of it a coarse patch, its triangles some 120 px across
    m = 4
    cy, cx = np.mgrid[0:m, 0:m].astype(np.float64)
    C = np.c_[cx.ravel() * 25 - 50, cy.ravel() * 25 - 20, 300 + 2 * cx.ravel()]
    j = (cy[:-1, :-1] * m + cx[:-1, :-1]).ravel().astype(np.int64) + len(X)
    F = np.r_[F, np.c_[j, j + m, j + 1], np.c_[j + 1, j + m, j + m + 1]]
    X = np.r_[X, C]
    cam = Camera("c", [[1500, 0, 640.3], [0, 1501, 500.7], [0, 0, 1]], [-0.25, 0.12, 0.001, -0.002, 0.0],
                 np.eye(3), np.zeros(3), (1280, 1024), "colour")
    rng = np.random.default_rng(3)
    uv = np.r_[rng.uniform(0, (1280, 1024), (300, 2)), cam.project(X[rng.choice(n * n, 200)]) + rng.normal(0, 0.3, (200, 2)),
               cam.project(X[F[-18:]].mean(1)), [[np.nan, np.nan], [5.0, 5.0]]]  # the coarse triangles' middles
    want = lift_to_surface(_scene(X, F), cam, uv)
    got = lift_to_surface(ray_scene(X, F, [cam], [uv]), cam, uv)
    assert np.isfinite(want).all(1).sum() > 200  # the projected points and some random rays meet the sheet
    assert (~np.isfinite(want).all(1)).sum() > 10
    assert (np.abs(want[:, 2] - 303) < 4).sum() >= 18  # rays stopped by the coarse patch
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=1e-4)


def test_a_fit_task_reads_the_template_again_when_its_files_change(tmp_path):
    """The per-process template of the fit tasks: the same object while the folder is unchanged,
    the new content (and key) once a file is rewritten."""
    from registration.layout import read_template, write_template
    from registration.take import _task_template, _template_key

    faces = np.array([[0, 1, 2], [1, 2, 3]], np.int32)
    groups = {"lips": [0, 1], "inner_lips": [1], "upper_face": [2, 3]}
    markers = [{"id": "p0", "kind": "point", "triangle": 0, "bary": [0.2, 0.3, 0.5]},
               {"id": "c0", "kind": "contour", "triangle": 1, "bary": [1.0, 0.0, 0.0], "contour": "upper"}]
    v = np.random.default_rng(1).normal(size=(4, 3))
    path = write_template(tmp_path / "tpl", v, faces, groups, markers)
    a, ka = _task_template(path)
    b, kb = _task_template(path)
    assert b is a and kb == ka == _template_key(read_template(path))
    write_template(path, v + 1.0, faces, groups, markers, overwrite=True)
    c, kc = _task_template(path)
    np.testing.assert_allclose(c.vertices, v + 1.0)
    assert kc != ka and kc == _template_key(read_template(path))


def test_the_take_detector_follows_the_faint_end_of_the_lip_line_and_keeps_the_strict_dots():
    """A painted line whose end fades (the lip outline round a mouth corner, seen at a grazing
    angle) and dots: detect_take_markers' outline reaches along the faint end, detect_markers' does not;
    both report the same dots."""
    from registration.markers import detect_take_markers

    H, W = 400, 500
    big = np.empty((H * SS, W * SS, 3), np.uint8)
    big[:] = (205, 150, 120)
    dots = [(60.0, 60.0), (160.0, 80.0), (260.0, 60.0), (360.0, 90.0), (440.0, 300.0)]
    for x, y in dots:
        cv2.circle(big, (int((x + 0.5) * SS - 0.5), int((y + 0.5) * SS - 0.5)), int(2.0 * SS), (40, 60, 165), -1)
    # the strong part of the line, y = 200 from x = 60 to 250, and its faint continuation to x = 400 (its
    # blueness a third of the strong paint's: between the faint and the strict thresholds)
    cv2.line(big, (60 * SS, 200 * SS), (250 * SS, 200 * SS), (40, 60, 165), int(1.6 * SS))
    cv2.line(big, (250 * SS, 200 * SS), (400 * SS, 200 * SS), (120, 110, 155), int(1.6 * SS))
    im = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)

    strict, take = detect_markers(im), detect_take_markers(im)
    np.testing.assert_array_equal(take.dots, strict.dots)
    assert len(strict.dots) == len(dots)
    assert np.linalg.norm(take.dots[:, None] - np.array(dots)[None], axis=2).min(1).max() < 0.3

    def reach(c):  # the farthest x along the line that the outline's pixels cover, and their spread off it
        on = c[np.abs(c[:, 1] - 200) < 2]
        return on[:, 0].max(), np.abs(c[:, 1] - 200).max()

    x_strict, off_strict = reach(strict.contour_pixels)
    x_take, off_take = reach(take.contour_pixels)
    assert x_strict < 260  # the strict threshold stops where the paint fades
    assert x_take > 390, x_take  # the faint one follows it to its end
    assert off_take < 2.5  # and stays on the line: no pixel of a dot or of the skin
    # the outline: every strict outline pixel, and of the faint detector's only those off the strict
    # line (its continuation), not its rim along it
    from scipy.spatial import cKDTree

    from registration.markers import detect_faint_markers

    got = {tuple(p) for p in take.contour_pixels}
    faint = detect_faint_markers(im).contour_pixels
    near = cKDTree(strict.contour_pixels).query(faint)[0] <= 1.5
    assert {tuple(p) for p in strict.contour_pixels} <= got
    assert got == {tuple(p) for p in strict.contour_pixels} | {tuple(p) for p in faint[~near]}
    assert near.sum() > 0  # the faint detector does see a rim, and it is left out
    # with a mask, the strict pass is detect_markers' with that mask, its threshold included: a mask round
    # one dot, whose blueness is under 0.1 % of the masked image but 3 % of the pixels inside the mask
    for box in ((slice(0, H), slice(0, 320)), (slice(290, 311), slice(430, 451))):
        mask = np.zeros((H, W), bool)
        mask[box] = True
        strict_m, take_m = detect_markers(im, mask=mask), detect_take_markers(im, mask=mask)
        np.testing.assert_array_equal(take_m.dots, strict_m.dots)
        np.testing.assert_array_equal(take_m.dot_areas, strict_m.dot_areas)
        assert len(strict_m.dots) == (3 if box[1].stop == 320 else 1)
        assert {tuple(p) for p in strict_m.contour_pixels} <= {tuple(p) for p in take_m.contour_pixels}
        assert not len(take_m.contour_pixels) or mask[take_m.contour_pixels[:, 1].astype(int),
                                                      take_m.contour_pixels[:, 0].astype(int)].all()


def test_blueness_and_its_percentile_match_their_definitions_on_any_8_bit_image():
    """The 8-bit blueness (OpenCV's saturating subtraction) against b - max(r, g) in floats, and its
    99.9th percentile from a histogram against np.percentile, on random images and edge cases."""
    from registration.markers import _p999, blueness

    rng = np.random.default_rng(4)
    shapes = [(1, 1), (1, 2), (1, 7), (3, 5), (37, 53), (384, 480)] + [tuple(rng.integers(1, 60, 2)) for _ in range(30)]
    for k, (h, w) in enumerate(shapes * 3):
        im = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        if k % 3 == 1:  # mostly skin, a few blue pixels: the percentile among many zeros
            im[..., 2] = np.minimum(im[..., 2], im[..., 0])
            im.reshape(-1, 3)[rng.choice(h * w, max(1, h * w // 500), replace=False)] = (20, 30, 240)
        if k % 3 == 2:
            im[:] = (200, 150, 120)  # no blue at all
        f = im.astype(np.float64)
        ref = np.clip(f[..., 2] - np.maximum(f[..., 0], f[..., 1]), 0, None)
        s = blueness(im)
        assert s.dtype == np.float32
        np.testing.assert_array_equal(s, ref)
        # np.percentile interpolates a float32 map in float32: the two agree to its rounding
        np.testing.assert_allclose(_p999(s, True), np.percentile(ref, 99.9), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(_p999(s, True), np.percentile(s, 99.9), rtol=1e-6, atol=1e-5)
    assert _p999(np.zeros((0,), np.float32), True) == 0.0  # an empty mask: no blueness


def test_the_seam_figure_is_the_rms_of_two_runs_differences_after_the_shared_first_frame(tmp_path):
    from lipcap.meshseq import MeshSequenceWriter
    from registration.bench import seam_errors

    rng = np.random.default_rng(3)
    faces, groups = np.array([[0, 1, 2], [1, 2, 3]]), {"lips": [0, 1], "inner_lips": [1], "upper_face": [2, 3]}
    a = rng.normal(size=(6, 4, 3)).astype(np.float32)
    shift = rng.normal(size=(6, 4, 3)).astype(np.float32) * np.arange(6, dtype=np.float32)[:, None, None] * 0.01
    b = a + shift  # frame 0 the same in both runs, later frames apart by growing amounts
    for name, v in (("anchored", a), ("chained", b)):
        with MeshSequenceWriter(tmp_path / name, faces, groups) as w:
            w.begin_sentence("s")
            for f in v:
                w.append(f)
    got = seam_errors(tmp_path / "anchored", tmp_path / "chained")
    d = np.linalg.norm(b[1:].astype(np.float64) - a[1:], axis=2)  # per vertex, frames 1..5
    assert got["seam_frames"] == 5
    assert got["seam_rms_mm"] == pytest.approx(np.sqrt(np.mean(d ** 2)), rel=1e-6)
    assert got["seam_rms_mm_max"] == pytest.approx(np.sqrt(np.mean(d ** 2, axis=1)).max(), rel=1e-6)
    assert got["seam_rms_mm_last"] == pytest.approx(np.sqrt(np.mean(d[-1] ** 2)), rel=1e-6)
    with MeshSequenceWriter(tmp_path / "short", faces, groups) as w:
        w.begin_sentence("s")
        w.append(a[0])
    with pytest.raises(ValueError, match="differ in shape"):
        seam_errors(tmp_path / "anchored", tmp_path / "short")
    assert seam_errors(tmp_path / "short", tmp_path / "short") == {"seam_frames": 0}  # one frame: no seam
