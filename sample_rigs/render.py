"""Exact ray casting through OpenCV cameras with Open3D's ``RaycastingScene``.

Every output pixel (OpenCV convention: pixel ``(u, v)`` is centred on the
integer coordinates, the image covers ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``)
is traced back through the lens: its distorted coordinates are undistorted
exactly by Newton's method on OpenCV's 5-term model, giving a pinhole ray in
the camera frame, then in the rig frame. Hits come from one Open3D
``RaycastingScene`` per mesh (exact ray-triangle intersection, triangle ids
and barycentric coordinates).

Public functions (also used by the stereo stage for bias sweeps):

- :func:`pixel_grid`, :func:`undistort_normalised`, :func:`camera_rays`
- :func:`make_scene`, :func:`cast`
- :func:`render_depth`
- :func:`ir_radiance`, :func:`render_ir`, :func:`render_colour`

Ray directions are ``R^T [x, y, 1]`` (not unit length), so the hit distance
``t`` Open3D returns *is* the depth ``z`` in that camera's frame.
"""

from __future__ import annotations

import functools

import numpy as np

from lipcap.rigfile import Camera
from sample_rigs.realism import ambient_field, camera_gain, subsurface_blur

__all__ = [
    "pixel_grid",
    "undistort_normalised",
    "distort_normalised",
    "camera_rays",
    "pixel_rays",
    "make_scene",
    "cast",
    "render_depth",
    "render_ir",
    "render_colour",
    "ir_radiance",
    "ir_specular",
    "vertex_normals",
]


def pixel_grid(size, supersample: int = 1, rows=None) -> np.ndarray:
    """Sample positions [H, W, S, 2] (u, v) of every pixel, ``S = supersample**2``.

    Samples are the centres of a regular ``s x s`` subdivision of each pixel
    (a box filter); with ``supersample=1`` the pixel centre itself. ``rows``
    (a ``(start, stop)`` pair) restricts the grid to those image rows.
    """
    w, h = int(size[0]), int(size[1])
    r0, r1 = (0, h) if rows is None else (int(rows[0]), int(rows[1]))
    s = int(supersample)
    off = (np.arange(s) + 0.5) / s - 0.5
    ou, ov = np.meshgrid(off, off)
    u = np.arange(w, dtype=np.float64)[None, :, None] + ou.ravel()[None, None, :]
    v = np.arange(r0, r1, dtype=np.float64)[:, None, None] + ov.ravel()[None, None, :]
    u, v = np.broadcast_arrays(u, v)
    return np.stack([u, v], -1)


def distort_normalised(xy, dist) -> np.ndarray:
    """OpenCV's distortion (k1 k2 p1 p2 k3) of normalised coordinates [N, 2]."""
    k1, k2, p1, p2, k3 = (float(d) for d in np.asarray(dist, np.float64).ravel()[:5])
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    f = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return np.stack([x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * f + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], -1)


def _newton_numpy(xd, yd, k1, k2, p1, p2, k3, iterations, tol):
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        f = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        g = 2 * k1 + r2 * (4 * k2 + r2 * 6 * k3)  # 2 d f / d(r2)
        ex = x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
        ey = y * f + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
        a = f + g * x * x + 2 * p1 * y + 6 * p2 * x
        b = g * x * y + 2 * p1 * x + 2 * p2 * y
        d = f + g * y * y + 6 * p1 * y + 2 * p2 * x
        det = a * d - b * b
        x -= (d * ex - b * ey) / det
        y -= (a * ey - b * ex) / det
        if max(np.abs(ex).max(initial=0), np.abs(ey).max(initial=0)) < tol:
            break
    return x, y


@functools.lru_cache(maxsize=1)
def _newton_kernel():
    import numba

    @numba.njit(cache=True, nogil=True)
    def newton(xd, yd, k1, k2, p1, p2, k3, iterations, tol, x, y):  # pragma: no cover - compiled
        for i in range(xd.size):
            xi, yi = xd[i], yd[i]
            for _ in range(iterations):
                r2 = xi * xi + yi * yi
                f = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
                g = 2 * k1 + r2 * (4 * k2 + r2 * 6 * k3)
                ex = xi * f + 2 * p1 * xi * yi + p2 * (r2 + 2 * xi * xi) - xd[i]
                ey = yi * f + p1 * (r2 + 2 * yi * yi) + 2 * p2 * xi * yi - yd[i]
                a = f + g * xi * xi + 2 * p1 * yi + 6 * p2 * xi
                b = g * xi * yi + 2 * p1 * xi + 2 * p2 * yi
                d = f + g * yi * yi + 6 * p1 * yi + 2 * p2 * xi
                det = a * d - b * b
                xi -= (d * ex - b * ey) / det
                yi -= (a * ey - b * ex) / det
                if abs(ex) < tol and abs(ey) < tol:
                    break
            x[i], y[i] = xi, yi

    return newton


def undistort_normalised(uv, camera: Camera, *, iterations: int = 20, tol: float = 1e-13, method: str = "numba") -> np.ndarray:
    """Invert OpenCV's lens model exactly: pixels [..., 2] -> normalised pinhole [..., 2].

    Parameters
    ----------
    uv : array_like [..., 2]
        Distorted (observed) pixel coordinates.
    camera : lipcap.rigfile.Camera
    iterations, tol : int, float
        Newton iterations at most, and the convergence threshold on the
        normalised residual (1e-13 is about 1e-10 px).
    method : {"numba", "numpy"}
        A compiled per-point loop (stops each point when it has converged) or
        the vectorised NumPy reference (the benchmark compares them).

    Returns
    -------
    ndarray [..., 2]
        ``(x, y)`` with ``K @ distort(x, y) == uv`` to float64 precision.

    Notes
    -----
    Written by hand: ``cv2.undistortPoints`` uses a fixed-point iteration
    that stops after 5 steps by default (errors of 1e-3 px and more towards
    the corners); Newton's method with the analytic 2x2 Jacobian of the
    model converges quadratically from the distorted point.
    """
    uv = np.asarray(uv, np.float64)
    K = camera.K
    k1, k2, p1, p2, k3 = (float(v) for v in camera.dist[:5])
    yd = (uv[..., 1] - K[1, 2]) / K[1, 1]
    xd = (uv[..., 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    if not np.any(camera.dist[:5]):
        return np.stack([xd, yd], -1)
    if method == "numba":
        shape = xd.shape
        xd, yd = np.ascontiguousarray(xd).ravel(), np.ascontiguousarray(yd).ravel()
        x, y = np.empty_like(xd), np.empty_like(yd)
        _newton_kernel()(xd, yd, k1, k2, p1, p2, k3, int(iterations), float(tol), x, y)
        return np.stack([x.reshape(shape), y.reshape(shape)], -1)
    if method != "numpy":
        raise ValueError(f"method must be 'numba' or 'numpy', not {method!r}")
    x, y = _newton_numpy(xd, yd, k1, k2, p1, p2, k3, iterations, tol)
    return np.stack([x, y], -1)


def camera_rays(camera: Camera, uv) -> tuple[np.ndarray, np.ndarray]:
    """Rays through distorted pixel positions, in rig coordinates.

    Parameters
    ----------
    camera : lipcap.rigfile.Camera
    uv : array_like [..., 2]
        Pixel positions (OpenCV convention, centres on integers).

    Returns
    -------
    origin : ndarray (3,)
        The camera centre (mm).
    directions : ndarray [..., 3]
        ``R^T [x, y, 1]``: the ray parameter along it is the camera-frame depth.
    """
    xy = undistort_normalised(uv, camera)
    d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1)
    return camera.centre, d @ camera.R


def _camera_key(camera: Camera, supersample: int):
    return (camera.K.tobytes(), camera.dist.tobytes(), camera.R.tobytes(), camera.t.tobytes(), camera.size, int(supersample))


@functools.lru_cache(maxsize=16)
def _pixel_rays_cached(key):
    K, dist, R, t, size, s = key
    cam = Camera("c", np.frombuffer(K).reshape(3, 3), np.frombuffer(dist), np.frombuffer(R).reshape(3, 3), np.frombuffer(t), size)
    o, d = camera_rays(cam, pixel_grid(size, s))
    rays = np.empty(d.shape[:-1] + (6,), np.float32)
    rays[..., :3] = o
    rays[..., 3:] = d
    rays.setflags(write=False)
    return rays


@functools.lru_cache(maxsize=16)
def _pixel_xy_cached(key):
    rays = _pixel_rays_cached(key)
    R = np.frombuffer(key[2]).reshape(3, 3)
    d = rays[..., 3:].astype(np.float64)
    xy = np.stack([d @ R[0], d @ R[1]], -1).astype(np.float32)  # (R d)_xy with (R d)_z = 1
    xy.setflags(write=False)
    return xy


def _trace(camera: Camera, scene, supersample: int, vertices=None):
    """Cast every pixel sample that can meet the mesh; returns (shape, rays, hits, flat index).

    With ``vertices``, only samples inside the bounding box of the vertices'
    pinhole projection are cast (exact: a triangle in front of the camera
    projects inside the box of its vertices in undistorted coordinates).
    """
    rays = pixel_rays(camera, supersample)
    shape = rays.shape[:-1]
    flat = rays.reshape(-1, 6)
    idx = None
    if vertices is not None:
        xc = np.asarray(vertices, np.float64) @ camera.R.T + camera.t
        if (xc[:, 2] > 1e-6).all():
            xn = xc[:, :2] / xc[:, 2:3]
            lo, hi = xn.min(0) - 1e-6, xn.max(0) + 1e-6
            xy = _pixel_xy_cached(_camera_key(camera, supersample)).reshape(-1, 2)
            idx = np.flatnonzero((xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0]) & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1]))
    if idx is None:
        idx = np.arange(flat.shape[0])
    sel = flat[idx]
    return shape, sel, cast(scene, sel), idx


def pixel_rays(camera: Camera, supersample: int = 1) -> np.ndarray:
    """Open3D ray array [H, W, S, 6] float32 (origin, direction) for every pixel sample.

    Cached per camera and supersampling factor (per process): a take renders
    the same rays every frame.
    """
    return _pixel_rays_cached(_camera_key(camera, supersample))


def make_scene(vertices, faces):
    """An Open3D ``RaycastingScene`` holding one triangle mesh (rig mm)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    v = o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32))
    f = o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32))
    scene.add_triangles(v, f)
    return scene


def cast(scene, rays) -> dict:
    """``scene.cast_rays`` on a [..., 6] float32 array; NumPy results, leading shape kept.

    Returns ``t_hit`` (inf for a miss), ``primitive_ids`` (uint32, ``INVALID_ID``
    for a miss), ``primitive_uvs`` (barycentric (u, v) of vertices 1 and 2),
    ``primitive_normals`` (geometric, unit).
    """
    import open3d as o3d

    shape = rays.shape[:-1]
    r = scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays.reshape(-1, 6), np.float32)))
    out = {k: r[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_uvs", "primitive_normals")}
    return {k: v.reshape(shape + v.shape[1:]) for k, v in out.items()}


def render_depth(camera: Camera, scene=None, *, vertices=None, faces=None, hits=None) -> np.ndarray:
    """Depth map [H, W] float32: camera-frame z (mm) of the surface at each pixel centre, NaN where none.

    Defined on the actual (distorted) image grid: pixel ``(u, v)``'s value is
    the z of the first surface point on the ray through the distorted pixel
    centre ``(u, v)``. Back-projecting ``z * undistort(u, v)`` gives that point.
    """
    if hits is None:
        if scene is None:
            scene = make_scene(vertices, faces)
        shape, _, h, idx = _trace(camera, scene, 1, vertices)
        hits = {"t_hit": _scatter(shape[:2], idx, h["t_hit"], np.inf)}
    t = hits["t_hit"].astype(np.float32)
    return np.where(np.isfinite(t), t, np.float32(np.nan)).astype(np.float32)


def _scatter(shape, idx, values, fill):
    out = np.full(int(np.prod(shape)), fill, np.float32)
    out[idx] = values
    return out.reshape(shape)


def ir_radiance(scene, points, normals, projectors, *, ambient: float = 0.03, albedo=None) -> np.ndarray:
    """IR radiance of surface points lit by the speckle projectors (view-independent).

    Parameters
    ----------
    scene : RaycastingScene
        For the shadow rays.
    points, normals : ndarray [N, 3]
        Surface points and unit normals (rig mm).
    projectors : iterable of sample_rigs.rig.Projector
    ambient : float
        Uniform IR ambient term (little else than speckle is seen).
    albedo : ndarray [N], optional
        IR albedo (default 1).

    Returns
    -------
    ndarray [N] float32
        Lambertian radiance: ``albedo * (ambient + sum_p power_p * pattern_p(x)
        * max(0, cos theta_p) * (d0 / d_p)^2 * visible_p(x))``, where the
        pattern is looked up where the point projects into projector ``p`` and
        ``visible_p`` is an occlusion test from the point towards the projector's
        centre. Nothing depends on the viewing camera, so both cameras of a pair
        see the same value at the same surface point.
    """
    import open3d as o3d

    from sample_rigs.speckle import pattern_lookup

    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    out = np.full(len(points), ambient, np.float64)
    for p in projectors:
        to_p = p.centre - points
        dist = np.linalg.norm(to_p, axis=1)
        cos = np.einsum("ij,ij->i", to_p, normals) / np.maximum(dist, 1e-12)
        lit = np.flatnonzero(cos > 0)
        if lit.size == 0:
            continue
        # shadow rays from the point to the projector (t = 1 at the projector); tnear skips
        # the point's own triangle (2e-5 of ~500 mm = 0.01 mm)
        rays = np.empty((lit.size, 6), np.float32)
        rays[:, :3] = points[lit]
        rays[:, 3:] = to_p[lit]
        occ = scene.test_occlusions(o3d.core.Tensor(rays), tnear=2e-5, tfar=1.0).numpy().astype(bool)
        lit = lit[~occ]
        if lit.size == 0:
            continue
        pat = pattern_lookup(p, p.project(points[lit]))
        out[lit] += p.power * pat * cos[lit] * (p.ref_distance_mm / dist[lit]) ** 2
    if albedo is not None:
        out *= albedo
    return out.astype(np.float32)


def ir_specular(scene, points, normals, projectors, view_origin, weight, *, strength: float, exponent: float) -> np.ndarray:
    """Blinn-Phong highlights of the speckle projectors (view-dependent), per point.

    Parameters
    ----------
    scene : RaycastingScene
        For the shadow rays.
    points, normals : ndarray [N, 3]
        Surface points and unit normals (rig mm).
    projectors : iterable of sample_rigs.rig.Projector
    view_origin : ndarray (3,)
        The viewing camera's centre.
    weight : ndarray [N]
        Where the surface is glossy (0..1; the lips' group); zero elsewhere.
    strength, exponent : float
        Lobe weight and Blinn exponent.

    Returns
    -------
    ndarray [N] float64
        ``weight * strength * sum_p power_p * pattern_p(x) * (d0 / d_p)^2 *
        max(0, n.l_p) * max(0, n.h_p)^exponent * visible_p(x)`` with ``h_p``
        the half vector of the directions to projector ``p`` and to the
        camera: a highlight carries the dots of the light that makes it.
    """
    import open3d as o3d

    from sample_rigs.speckle import pattern_lookup

    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    weight = np.asarray(weight, np.float64).reshape(-1)
    out = np.zeros(len(points))
    glossy = np.flatnonzero(weight > 0)
    if glossy.size == 0 or strength == 0:
        return out
    x, n = points[glossy], normals[glossy]
    v = np.asarray(view_origin, np.float64) - x
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    for p in projectors:
        to_p = p.centre - x
        dist = np.linalg.norm(to_p, axis=1)
        l = to_p / np.maximum(dist, 1e-12)[:, None]
        cos = np.einsum("ij,ij->i", l, n)
        hv = l + v
        hv /= np.maximum(np.linalg.norm(hv, axis=1, keepdims=True), 1e-12)
        lobe = np.maximum(0.0, np.einsum("ij,ij->i", hv, n)) ** exponent
        lit = np.flatnonzero((cos > 0) & (lobe > 1e-6))
        if lit.size == 0:
            continue
        rays = np.empty((lit.size, 6), np.float32)
        rays[:, :3] = x[lit]
        rays[:, 3:] = to_p[lit]
        occ = scene.test_occlusions(o3d.core.Tensor(rays), tnear=2e-5, tfar=1.0).numpy().astype(bool)
        lit = lit[~occ]
        if lit.size == 0:
            continue
        pat = pattern_lookup(p, p.project(x[lit]))
        out[glossy[lit]] += strength * p.power * pat * cos[lit] * lobe[lit] * (p.ref_distance_mm / dist[lit]) ** 2
    return out * weight


def vertex_normals(vertices, faces) -> np.ndarray:
    """Area-weighted unit vertex normals [V, 3] (for smooth shading)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _shade_rays(shape, rays, hits, idx, fn, background, *, faces=None, vnormals=None):
    """Apply ``fn(points, normals, ids, uvs, t)`` to the samples that hit; average the supersamples.

    ``rays``/``hits`` are the cast samples at flat positions ``idx`` of the
    sample grid ``shape`` ([H, W, S]). Normals face the ray's origin
    (two-sided surface): the geometric normal, or the barycentric
    interpolation of ``vnormals`` when given (smooth shading).
    """
    t_sel = hits["t_hit"].reshape(-1)
    hit = np.flatnonzero(np.isfinite(t_sel))
    r = rays.reshape(-1, 6)[hit].astype(np.float64)
    t = t_sel[hit].astype(np.float64)
    pts = r[:, :3] + r[:, 3:] * t[:, None]
    ids = hits["primitive_ids"].reshape(-1)[hit].astype(np.int64)
    uv = hits["primitive_uvs"].reshape(-1, 2)[hit].astype(np.float64)
    geo = hits["primitive_normals"].reshape(-1, 3)[hit].astype(np.float64)
    flip = np.einsum("ij,ij->i", geo, r[:, 3:]) > 0
    geo[flip] *= -1
    if vnormals is not None:
        tri = np.asarray(faces)[ids]
        w = np.c_[1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]]
        nrm = np.einsum("nk,nkj->nj", w, vnormals[tri])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        nrm[np.einsum("ij,ij->i", nrm, geo) < 0] *= -1
    else:
        nrm = geo
    vals = np.asarray(fn(pts, nrm, ids, uv, t), np.float32)
    chans = vals.shape[1:]
    img = np.empty((int(np.prod(shape)),) + chans, np.float32)
    img[...] = background
    img[idx[hit]] = vals
    return img.reshape(tuple(shape) + chans).mean(axis=2)


def _depth_from(camera, scene, supersample, vertices, shape, hits, idx):
    if supersample == 1:
        return render_depth(camera, hits={"t_hit": _scatter(shape[:2], idx, hits["t_hit"], np.inf)})
    return render_depth(camera, scene, vertices=vertices)


def render_ir(camera: Camera, vertices=None, faces=None, projectors=(), *, scene=None, supersample: int = 1,
              sensor=None, rng=None, ambient: float = 0.03, albedo: float = 0.9, background: float = 0.0,
              exposure: float = 0.8, realism=None, lip_weight=None, subframes=None, realism_seed=(0, 0)):
    """Render one IR camera image of a triangle mesh lit by speckle projectors.

    Parameters
    ----------
    camera : lipcap.rigfile.Camera
    vertices : ndarray [V, 3], faces : ndarray [T, 3]
        The mesh in rig coordinates (mm). With ``scene`` (an Open3D scene of
        the same mesh, reused for all cameras of a frame) they may be omitted;
        they are needed for smooth (vertex-normal) shading.
    projectors : iterable of sample_rigs.rig.Projector
        Usually ``default_rig(...)[1].values()``.
    scene : RaycastingScene, optional
        Reused when given (one per frame for all cameras).
    supersample : int
        ``s x s`` box-filtered samples per pixel (anti-aliasing).
    sensor : sample_rigs.sensor.Sensor, optional
        Applied to the radiance image; ``None`` returns the ideal float image.
    rng : numpy Generator, optional
        For the sensor noise.
    exposure : float
        Radiance to linear sensor signal (0..1) scale.
    realism : sample_rigs.realism.Realism, optional
        Skin and camera effects (see :mod:`sample_rigs.realism`); ``None`` or
        every effect off renders exactly as without it.
    lip_weight : ndarray [V], optional
        Per vertex, 1 on the lips' group (their scattering and gloss); none: all skin.
    subframes : list of (vertices [V, 3], scene), optional
        The mesh at the sub-frame instants of the shutter (an odd count, the
        middle one this frame's; :func:`sample_rigs.realism.subframe_times`),
        for the motion blur; none: the mesh does not move.
    realism_seed : tuple of int
        (take seed, camera index): this camera's gain, black level and ambient field.

    Returns
    -------
    image : ndarray [H, W]
        ``sensor.apply(...)`` output (uint8 or uint16), or float32 linear
        signal (0..1, clipped) without a sensor.
    depth : ndarray [H, W] float32
        Camera-frame z (mm) at each pixel centre (distorted grid), NaN where
        no surface (see :func:`render_depth`).
    """
    if realism is not None and realism.any:
        return _render_ir_real(camera, vertices, faces, projectors, scene=scene, supersample=supersample, sensor=sensor,
                               rng=rng, ambient=ambient, albedo=albedo, background=background, exposure=exposure,
                               realism=realism, lip_weight=lip_weight, subframes=subframes, realism_seed=realism_seed)
    if scene is None:
        scene = make_scene(vertices, faces)
    projectors = list(projectors)
    shape, rays, hits, idx = _trace(camera, scene, supersample, vertices)
    vn = vertex_normals(vertices, faces) if vertices is not None and faces is not None else None
    rad = _shade_rays(shape, rays, hits, idx, lambda p, n, i, uv, t: ir_radiance(scene, p, n, projectors, ambient=ambient, albedo=albedo),
                      background, faces=faces, vnormals=vn)
    depth = _depth_from(camera, scene, supersample, vertices, shape, hits, idx)
    signal = np.clip(rad * exposure, 0, 1).astype(np.float32)
    if sensor is not None:
        return sensor.apply(signal, rng=rng, camera=camera), depth
    return signal, depth


def _render_ir_real(camera, vertices, faces, projectors, *, scene, supersample, sensor, rng, ambient, albedo, background,
                    exposure, realism, lip_weight, subframes, realism_seed):
    """:func:`render_ir` with the effects of :mod:`sample_rigs.realism` (in their physical order)."""
    if vertices is None or faces is None:
        raise ValueError("render_ir with realism needs vertices and faces")
    projectors = list(projectors)
    faces = np.asarray(faces)
    lw = np.zeros(len(vertices)) if lip_weight is None else np.asarray(lip_weight, np.float64).reshape(-1)
    if lw.shape != (len(vertices),):
        raise ValueError(f"lip_weight must have one value per vertex ({len(vertices)}), not {lw.shape}")
    if not realism.motion_blur or not subframes:
        subframes = [(vertices, scene)]
    if len(subframes) % 2 == 0:
        raise ValueError(f"subframes must be an odd count (the middle one is the frame's instant), not {len(subframes)}")
    glossy = realism.specular and lw.any()
    rad_sum, lips, slant, depth = None, None, None, None
    centre = camera.centre
    for k, (vk, sk) in enumerate(subframes):
        vk = np.asarray(vk, np.float64)
        sk = make_scene(vk, faces) if sk is None else sk
        shape, rays, hits, idx = _trace(camera, sk, supersample, vk)

        def shade(p, n, ids, uv, t, sk=sk):
            w = np.c_[1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]]
            lip = np.einsum("nk,nk->n", w, lw[faces[ids]])
            rad = ir_radiance(sk, p, n, projectors, ambient=ambient, albedo=albedo).astype(np.float64)
            if glossy:
                rad += ir_specular(sk, p, n, projectors, camera.centre, lip, strength=realism.specular_strength,
                                   exponent=realism.specular_exponent)
            # the surface's foreshortening against a fronto-parallel plane's (1 there): the image scale
            # of the surface is f / z * sqrt(|n.(c - p)| / z) (see sample_rigs.realism.subsurface_blur)
            q = np.abs(np.einsum("ij,ij->i", n, centre - p)) / np.maximum(t, 1e-9)
            return np.c_[rad, lip, q]

        img = _shade_rays(shape, rays, hits, idx, shade, np.float32([background, 0.0, 1.0]), faces=faces,
                          vnormals=vertex_normals(vk, faces))
        rad_sum = img[..., 0].astype(np.float64) if rad_sum is None else rad_sum + img[..., 0]
        if k == len(subframes) // 2:  # the frame's instant: its truth depth and materials
            lips, slant = img[..., 1], img[..., 2]
            depth = _depth_from(camera, sk, supersample, vk, shape, hits, idx)
    rad = (rad_sum / len(subframes)).astype(np.float32)
    if realism.subsurface:
        rad = subsurface_blur(rad, depth, lips, camera, realism, foreshortening=slant)
    gain, black = camera_gain(realism, realism_seed, realism_seed[-1]) if realism.gain_mismatch else (1.0, 0.0)
    signal = rad * np.float32(exposure * gain)
    if realism.ambient:
        signal = signal + ambient_field(signal.shape, realism, realism_seed)
    signal = np.clip(signal, 0, 1).astype(np.float32)
    if sensor is not None:
        return sensor.apply(signal, rng=rng, camera=camera, black_level=black), depth
    return np.clip(signal + np.float32(black), 0, 1).astype(np.float32), depth


def render_colour(camera: Camera, vertices=None, faces=None, *, rest_vertices=None, markers=None, lip_outline=None, scene=None,
                  albedo_fn=None, supersample: int = 1, sensor=None, rng=None, lights=None, exposure: float = 0.9,
                  background=(0.06, 0.06, 0.07)):
    """Render one colour camera image: textured, shaded skin with painted markers.

    Parameters
    ----------
    camera : lipcap.rigfile.Camera
    vertices, faces : ndarray
        The deformed mesh (rig mm); ``rest_vertices`` (same topology) fix the
        skin texture and the markers to the surface (default: ``vertices``).
    markers : sample_rigs.markers.MarkerSet, optional
        Painted markers, attached by triangle id and barycentric coordinates.
    lip_outline : ndarray [K, 3], optional
        Reference-face lip outline for the lip colour (see :func:`sample_rigs.speckle.skin_albedo`).
    albedo_fn : callable, optional
        ``albedo_fn(rest_points [N, 3]) -> [N, 3]`` replaces the procedural skin
        (e.g. a uniform albedo, to measure paint coverage exactly).
    lights : list of (position (3,), power), optional
        Point lights in rig coordinates (default: two studio lights near the pods).
    sensor, rng, supersample, exposure : see :func:`render_ir`.

    Returns
    -------
    image : ndarray [H, W, 3]
        RGB; uint8/uint16 through the sensor, else float32 in 0..1.
    depth : ndarray [H, W] float32
    """
    from sample_rigs.markers import paint
    from sample_rigs.speckle import skin_albedo, skin_albedo_coarse

    if scene is None:
        scene = make_scene(vertices, faces)
    faces = np.asarray(faces)
    rest = np.asarray(vertices if rest_vertices is None else rest_vertices, np.float64)
    if lights is None:
        lights = [(np.array([-320.0, 180.0, 480.0]), 1.0), (np.array([320.0, 180.0, 480.0]), 1.0)]
    shape, rays, hits, idx = _trace(camera, scene, supersample, vertices)
    f_px = camera.K[0, 0]
    # the smooth part of the skin texture at the vertices, interpolated; pores per sample
    coarse_v = skin_albedo_coarse(rest, lip_outline=lip_outline) if albedo_fn is None else None
    near = None if markers is None else markers.near_triangles(rest, faces)

    def shade(p, n, ids, uv, t):
        tri = faces[ids]
        w = np.c_[1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]]
        rest_p = np.einsum("nk,nkj->nj", w, rest[tri])
        if albedo_fn is None:
            alb = skin_albedo(rest_p, lip_outline=lip_outline, coarse=np.einsum("nk,nkj->nj", w, coarse_v[tri]))
        else:
            alb = np.array(albedo_fn(rest_p), np.float64).reshape(-1, 3)
        if markers is not None:
            # paint edges ramp over one sub-sample's footprint on the skin (depth / focal / s)
            sel = np.flatnonzero(near[ids])
            alb[sel] = paint(markers, rest_p[sel], alb[sel], footprint_mm=t[sel] / f_px / supersample)
        e = np.full(len(p), 0.18)
        for pos, power in lights:
            L = pos - p
            d = np.linalg.norm(L, axis=1)
            e += power * np.maximum(0, np.einsum("ij,ij->i", L, n) / d) * (560.0 / d) ** 2 * 0.55
        return alb * e[:, None]

    img = _shade_rays(shape, rays, hits, idx, shade, np.asarray(background, np.float32), faces=faces,
                      vnormals=vertex_normals(vertices, faces) if vertices is not None else None)
    depth = _depth_from(camera, scene, supersample, vertices, shape, hits, idx)
    signal = np.clip(img * exposure, 0, 1).astype(np.float32)
    if sensor is not None:
        return sensor.apply(signal, rng=rng, camera=camera), depth
    return signal, depth
