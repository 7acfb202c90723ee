"""Rendered truth: exact depth, view-independent speckle, markers where they truly are."""

import cv2
import numpy as np
import open3d as o3d
import pytest

from sample_rigs.face import build_face
from lipcap.rigfile import Camera
from sample_rigs.markers import PAINT_RGB, marker_positions, place_markers, vermilion_outline
from sample_rigs.render import camera_rays, cast, ir_radiance, make_scene, render_colour, render_depth, render_ir, vertex_normals
from sample_rigs.rig import Projector, default_rig, look_at


@pytest.fixture(scope="module")
def face():
    return build_face()


@pytest.fixture(scope="module")
def small_rig():
    return default_rig(320, 256)


def _backproject(cam, depth):
    v, u = np.nonzero(np.isfinite(depth))
    uv = np.c_[u, v].astype(np.float64)
    o, d = camera_rays(cam, uv)
    return uv, o + d * depth[v, u, None].astype(np.float64)


def test_depth_of_a_plane_matches_closed_form_through_opencv_undistortion(small_rig):
    rig, _ = small_rig
    cam = rig["right_ir0"]
    # a large plane through the face origin, tilted; two triangles
    n = np.array([0.2, -0.1, 1.0])
    n /= np.linalg.norm(n)
    a = np.cross(n, [0, 1, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    V = np.array([a + b, a - b, -a - b, -a + b]) * 2000.0
    depth = render_depth(cam, vertices=V, faces=np.array([[0, 1, 2], [0, 2, 3]]))
    assert np.isfinite(depth).all()
    w, h = cam.size
    uv = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 1, 2).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    xy = cv2.undistortPoints(uv, cam.K, cam.dist, None, None, None, crit).reshape(-1, 2)
    ray_cam = np.c_[xy, np.ones(len(xy))]
    n_cam = cam.R @ n
    # plane n . X = 0 in rig -> n_cam . x_cam = n_cam . t in camera coordinates; x_cam = z * ray
    z = (n_cam @ cam.t) / (ray_cam @ n_cam)
    rel = np.abs(depth.reshape(-1) - z) / z
    assert rel.max() < 2e-6  # float32 storage of mm depths


def test_depth_backprojects_to_the_same_surface_point_in_the_pair_camera(face, small_rig):
    rig, _ = small_rig
    A, B = rig["left_ir0"], rig["left_ir1"]
    depth = render_depth(A, vertices=face.vertices, faces=face.faces)
    uvA, X = _backproject(A, depth)
    assert len(X) > 5000
    scene = make_scene(face.vertices, face.faces)
    dist = scene.compute_distance(o3d.core.Tensor(X.astype(np.float32))).numpy()
    assert np.percentile(dist, 99) < 2e-3  # on the surface (float32 scene)
    uvB = B.project(X)
    w, h = B.size
    inside = (uvB[:, 0] > 0) & (uvB[:, 0] < w - 1) & (uvB[:, 1] > 0) & (uvB[:, 1] < h - 1)
    oB, dB = camera_rays(B, uvB[inside])
    rays = np.c_[np.broadcast_to(oB, dB.shape), dB].astype(np.float32)
    hit = cast(scene, rays)
    XB = oB + dB * hit["t_hit"][:, None].astype(np.float64)
    same = np.linalg.norm(XB - X[inside], axis=1) < 1.0  # not occluded in B
    assert same.mean() > 0.8
    err = np.linalg.norm(A.project(XB[same]) - uvA[inside][same], axis=1)
    assert err.max() < 0.01


def test_speckle_radiance_is_the_same_seen_from_both_cameras_of_a_pair(face, small_rig):
    rig, projectors = small_rig
    A, B = rig["right_ir0"], rig["right_ir1"]
    scene = make_scene(face.vertices, face.faces)
    vn = vertex_normals(face.vertices, face.faces)
    depth = render_depth(A, scene)
    uvA, X = _backproject(A, depth)
    uvB = B.project(X)
    oB, dB = camera_rays(B, uvB)
    hit = cast(scene, np.c_[np.broadcast_to(oB, dB.shape), dB].astype(np.float32))
    XB = oB + dB * hit["t_hit"][:, None].astype(np.float64)
    ok = np.linalg.norm(XB - X, axis=1) < 0.01
    assert ok.mean() > 0.8

    def normals_at(hits, sel):
        tri = face.faces[hits["primitive_ids"][sel].astype(np.int64)]
        uv = hits["primitive_uvs"][sel].astype(np.float64)
        w = np.c_[1 - uv.sum(1), uv]
        n = np.einsum("nk,nkj->nj", w, vn[tri])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    hA = cast(scene, np.c_[np.broadcast_to(A.centre, X.shape), X - A.centre].astype(np.float32))
    rA = ir_radiance(scene, X[ok], normals_at(hA, ok), projectors.values())
    rB = ir_radiance(scene, XB[ok], normals_at(hit, ok), projectors.values())
    assert rA.std() > 0.05  # there is speckle to compare
    diff = np.abs(rA - rB) / rA.max()
    # float32 hit points differ by ~1e-4 mm: the pattern is steep, and a point on a shadow's
    # edge may fall either side of it, so a few in ten thousand may differ
    assert np.percentile(diff, 99.5) < 1e-4
    assert (diff > 1e-3).mean() < 1e-3


def test_speckle_images_of_a_pair_agree_after_warping_by_true_depth(face, small_rig):
    rig, projectors = small_rig
    A, B = rig["left_ir0"], rig["left_ir1"]
    scene = make_scene(face.vertices, face.faces)
    imA, depth = render_ir(A, face.vertices, face.faces, projectors.values(), scene=scene, supersample=3)
    imB, _ = render_ir(B, face.vertices, face.faces, projectors.values(), scene=scene, supersample=3)
    uvA, X = _backproject(A, depth)
    uvB = B.project(X).astype(np.float32)
    warped = cv2.remap(imB, uvB[:, 0].reshape(1, -1), uvB[:, 1].reshape(1, -1), cv2.INTER_LINEAR).ravel()
    a = imA[uvA[:, 1].astype(int), uvA[:, 0].astype(int)]
    # compare only where B sees the same point (not occluded) away from silhouettes
    scene_hit = cast(scene, np.c_[np.broadcast_to(B.centre, X.shape), X - B.centre].astype(np.float32))["t_hit"]
    ok = (scene_hit > 1 - 1e-4) & (cv2.erode(np.isfinite(depth).astype(np.uint8), np.ones((5, 5)))[uvA[:, 1].astype(int), uvA[:, 0].astype(int)] > 0)
    ncc = np.corrcoef(a[ok], warped[ok])[0, 1]
    assert ncc > 0.9


def test_shadowed_surface_gets_no_speckle():
    # a wall at z = 0 and a small square occluder 100 mm in front of it, lit by one projector
    R, t = look_at([0, 0, 500.0], [0, 0, 0])
    proj = Projector("p", [[600, 0, 319.5], [0, 600, 255.5], [0, 0, 1]], R, t, (640, 512), seed=1, density=0.3)
    wall = np.array([[-300, -300, 0], [300, -300, 0], [300, 300, 0], [-300, 300, 0]], float)
    occ = np.array([[-20, -20, 100], [20, -20, 100], [20, 20, 100], [-20, 20, 100]], float)
    V = np.r_[wall, occ]
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    scene = make_scene(V, F)
    g = np.linspace(-60, 60, 41)
    P = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    P = np.c_[P, np.zeros(len(P))]
    r = ir_radiance(scene, P, np.tile([0, 0, 1.0], (len(P), 1)), [proj], ambient=0.02)
    # the shadow of the occluder on the wall: a square of side 40 * 500 / 400 = 50 mm
    inside = (np.abs(P[:, 0]) < 24) & (np.abs(P[:, 1]) < 24)
    outside = (np.abs(P[:, 0]) > 26) | (np.abs(P[:, 1]) > 26)
    assert np.allclose(r[inside], 0.02, atol=1e-7)
    assert r[outside].max() > 0.3 and (r[outside] > 0.03).mean() > 0.3


def _crop(cam, u0, v0, w, h):
    """The same camera restricted to a window of its image (exact: the lens acts on K^-1 uv)."""
    K = cam.K.copy()
    K[0, 2] -= u0
    K[1, 2] -= v0
    return Camera(cam.name, K, cam.dist, cam.R, cam.t, (w, h), cam.kind)


def test_point_markers_render_at_their_true_projections_in_colour(face):
    rig, _ = default_rig(1280, 1024)
    full = rig["right_colour"]
    outline = vermilion_outline(face)
    ms = place_markers(face.vertices, face.faces, face.groups, n_points=40, seed=3, outline=outline)
    X = marker_positions(ms, face.vertices, face.faces)
    uv_full = full.project(X)
    pts = np.flatnonzero(np.asarray(ms.kinds) == "point")
    lo = np.floor(uv_full[pts].min(0)).astype(int) - 20
    hi = np.ceil(uv_full[pts].max(0)).astype(int) + 20
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.array(full.size) - 1)
    cam = _crop(full, lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1])
    scene = make_scene(face.vertices, face.faces)
    grey = lambda p: np.full((len(p), 3), 0.8)  # noqa: E731 - uniform skin: coverage is then exact
    blue = lambda p: np.tile(PAINT_RGB, (len(p), 1))  # noqa: E731
    kw = dict(scene=scene, supersample=2)
    painted = render_colour(cam, face.vertices, face.faces, markers=ms, albedo_fn=grey, **kw)[0][..., 0]
    bare = render_colour(cam, face.vertices, face.faces, albedo_fn=grey, **kw)[0][..., 0]
    allblue = render_colour(cam, face.vertices, face.faces, albedo_fn=blue, **kw)[0][..., 0]
    depth = render_depth(cam, scene)
    with np.errstate(invalid="ignore", divide="ignore"):
        cover = np.nan_to_num((bare - painted) / (bare - allblue))  # paint coverage of each pixel
    uv = cam.project(X)
    vn = vertex_normals(face.vertices, face.faces)
    nrm = np.einsum("mk,mkj->mj", ms.bary, vn[face.faces[ms.triangle]])
    errs = []
    for i in pts:
        u, v = np.round(uv[i]).astype(int)
        r = int(np.ceil(ms.size_mm[i] / 2 * cam.K[0, 0] / 450)) + 3
        win = cover[v - r:v + r + 1, u - r:u + r + 1].astype(np.float64)
        dwin = depth[v - r:v + r + 1, u - r:u + r + 1]
        view = cam.centre - X[i]
        cos = nrm[i] @ view / np.linalg.norm(view)
        # a whole dot facing the camera (obliquely seen dots on the curved skin have a true centroid
        # shift: the patch bulges by r^2 / 2R), away from silhouettes and from other paint
        if (win.shape != (2 * r + 1, 2 * r + 1) or cos < 0.7 or not np.isfinite(dwin).all()
                or np.abs(np.diff(dwin, axis=0)).max() > 1 or np.abs(np.diff(dwin, axis=1)).max() > 1 or win[[0, -1], :].max() > 1e-3 or win[:, [0, -1]].max() > 1e-3):
            continue
        yy, xx = np.mgrid[v - r:v + r + 1, u - r:u + r + 1]
        c = np.array([(win * xx).sum(), (win * yy).sum()]) / win.sum()
        errs.append(np.linalg.norm(c - uv[i]))
    assert len(errs) >= 8
    assert np.median(errs) < 0.05
    assert max(errs) < 0.1
