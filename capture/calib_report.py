"""How good a calibration is: figures, epipolar error of rectified pairs, PNGs.

The report of ``lipcap calibrate --report DIR``:

``DIR/calibration.json``
    Everything :func:`summary` returns (per camera and per pair RMS, per-view
    errors, rejected views with their reasons, uncertainties).
``DIR/<camera>.png``
    The image area with every detected corner (coverage; colour = view) and
    its residual vector (projected minus detected), magnified; cells of an
    8 x 6 grid without a corner shaded, uncovered image corners in orange
    (:func:`image_coverage`).
``DIR/rectified_<a>_<b>.png``
    One board view of each stereo pair after rectification, with the
    epipolar lines drawn: corners must sit on the same line in both images.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, Delaunay, QhullError

from capture.detect import read_gray
from capture.extrinsics import relative_pose
from lipcap.atomic import atomic_dir, atomic_path, save_json
from lipcap.rigfile import Camera, Rig

__all__ = ["image_coverage", "coverage_warnings", "distortion_error_px", "stereo_rectification", "epipolar_errors", "summary", "camera_figure", "rectified_figure", "write_report"]


def _displacement(u, K, dist, size):
    """Lens displacement (distorted minus ideal pixel) at pixels ``u`` [n, 2] under (K, dist)."""
    x = Camera("", K, dist, np.eye(3), np.zeros(3), size).undistort(u)
    ideal = x @ K[:2, :2].T + K[:2, 2]
    return u - ideal


_CORNER_NAMES = ("top-left", "top-right", "bottom-left", "bottom-right")


def image_coverage(points, size, *, grid=(8, 6)) -> dict:
    """How much of the image the detected board corners cover.

    Parameters
    ----------
    points : ndarray [n, 2]
        Pixels of every corner used for one camera.
    size : (w, h)
    grid : (int, int)
        Cells across and down the image.

    Returns
    -------
    dict
        ``cells_pct``: share of the ``grid`` cells holding at least one corner;
        ``hull_pct``: area of the corners' convex hull over the image area;
        ``image_corners_covered``: how many of the four corner cells (the
        outer ``1/grid`` of the image at each corner) hold a corner;
        ``uncovered_image_corners``: their names (``top-left``, ...);
        ``occupancy``: corners per cell, [grid_y][grid_x].

    Notes
    -----
    The lens model is fitted where the board was seen and extrapolated
    elsewhere; a corner cell without a detection is where the distortion is
    least determined (on real rigs the usual cause of bad distortion at the
    image edges).
    """
    w, h = size
    gx, gy = grid
    p = np.asarray(points, np.float64).reshape(-1, 2)
    p = p[np.isfinite(p).all(1)]
    occ = np.zeros((gy, gx), int)
    if len(p):
        np.add.at(occ, (np.clip((p[:, 1] * gy / h).astype(int), 0, gy - 1),
                        np.clip((p[:, 0] * gx / w).astype(int), 0, gx - 1)), 1)
    hull = 0.0
    if len(p) >= 3:
        try:
            hull = float(ConvexHull(p).volume) / (w * h)
        except QhullError:
            hull = 0.0
    corner_cells = [occ[0, 0], occ[0, -1], occ[-1, 0], occ[-1, -1]]
    return {
        "cells_pct": _r(100.0 * (occ > 0).mean(), 1),
        "hull_pct": _r(100.0 * hull, 1),
        "image_corners_covered": int(sum(c > 0 for c in corner_cells)),
        "uncovered_image_corners": [n for n, c in zip(_CORNER_NAMES, corner_cells) if c == 0],
        "grid": [gx, gy],
        "occupancy": occ.tolist(),
    }


def coverage_warnings(cameras: dict) -> list[str]:
    """One line per camera whose image corners hold no detected board corner (``summary()["cameras"]``)."""
    out = []
    for n, c in cameras.items():
        cov = c.get("coverage", {})
        miss = cov.get("uncovered_image_corners", [])
        if miss:
            gx, gy = cov["grid"]
            out.append(f"camera {n}: no board corner detected in the image's {', '.join(miss)} corner"
                       f"{'s' if len(miss) > 1 else ''} (outer 1/{gx} x 1/{gy} of the image); the lens distortion "
                       "there is extrapolated: add views with the board in those corners")
    return out


def distortion_error_px(K, dist, K_true, dist_true, size, *, grid: int = 24, margin: float = 0.0,
                        region=None) -> float:
    """Largest difference between two lens distortions over the image, pixels.

    The distortion field (where a pixel's ray would land without distortion
    minus where it lands) of each model is evaluated on a ``grid x grid``
    lattice over the image and the largest difference is returned, so a
    distortion is judged by what it does to pixels, not by its coefficients
    (which trade off against each other).

    Parameters
    ----------
    K, dist : estimated camera matrix and ``k1 k2 p1 p2 k3``
    K_true, dist_true : the true ones
    size : (w, h)
    margin : float
        Fraction of the image left out at each border.
    region : ndarray [n, 2], optional
        Only lattice points inside the convex hull of these pixels count
        (e.g. all detected corners: the area the calibration has seen; a
        lens model is an extrapolation beyond it).
    """
    w, h = size
    us = np.linspace(margin * (w - 1), (1 - margin) * (w - 1), grid)
    vs = np.linspace(margin * (h - 1), (1 - margin) * (h - 1), grid)
    u = np.stack(np.meshgrid(us, vs), -1).reshape(-1, 2).astype(np.float64)
    if region is not None:
        u = u[Delaunay(np.asarray(region, np.float64).reshape(-1, 2)).find_simplex(u) >= 0]
        if not len(u):
            return float("nan")
    d = _displacement(u, np.asarray(K, np.float64), np.asarray(dist, np.float64), size) - _displacement(
        u, np.asarray(K_true, np.float64), np.asarray(dist_true, np.float64), size)
    return float(np.linalg.norm(d, axis=1).max())


def stereo_rectification(rig: Rig, pair, *, alpha: float = 0.0):
    """``cv2.stereoRectify`` for a pair of the rig.

    Returns
    -------
    dict
        ``R1 R2 P1 P2 Q`` and ``vertical`` (True when the baseline is mostly
        along y, so that epipolar lines are image columns).
    """
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    a, b = rig[pair[0]], rig[pair[1]]
    R, T = relative_pose(a, b)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(a.K, a.dist, b.K, b.dist, a.size, R, T.reshape(3, 1), alpha=alpha)
    return {"R1": R1, "R2": R2, "P1": P1, "P2": P2, "Q": Q, "vertical": bool(abs(P2[1, 3]) > abs(P2[0, 3]))}


def epipolar_errors(rig: Rig, pair, observations: dict) -> dict:
    """Epipolar error of a rectified pair on the detected board corners.

    Parameters
    ----------
    rig : Rig
    pair : (str, str)
    observations : dict (camera, view) -> (ids, corners)
        Detected corners (not reprojections).

    Returns
    -------
    dict
        ``rms_px``, ``max_px``, ``corners`` (how many were compared) and
        ``views`` (view -> RMS). The error of a corner seen by both cameras
        is the difference of its rectified coordinate across the baseline
        (``y`` for a horizontal pair), after ``cv2.undistortPoints`` with
        each camera's rectifying rotation and projection, expressed in the
        pixels of the source cameras (the rectified focal length of
        ``alpha=0`` zooms by up to 2x on this rig: divided out with the mean
        source focal length, so the figure is comparable to the detection
        noise, about sigma * sqrt(2)).
    """
    a, b = pair
    rect = stereo_rectification(rig, pair)
    axis = 0 if rect["vertical"] else 1
    to_source = 0.5 * (rig[a].K[axis, axis] + rig[b].K[axis, axis]) / rect["P1"][axis, axis]
    views = sorted({v for (c, v) in observations if c == a} & {v for (c, v) in observations if c == b})
    per_view, allerr = {}, []
    for v in views:
        ia, ca = observations[(a, v)]
        ib, cb = observations[(b, v)]
        common, ka, kb = np.intersect1d(ia, ib, return_indices=True)
        if len(common) == 0:
            continue
        # OpenCV's default criteria of cv2.undistortPoints: 5 iterations
        ua = rig[a].undistort(ca[ka], R=rect["R1"], P=rect["P1"], iterations=5, eps=None)
        ub = rig[b].undistort(cb[kb], R=rect["R2"], P=rect["P2"], iterations=5, eps=None)
        e = (ua[:, axis] - ub[:, axis]) * to_source
        per_view[v] = float(np.sqrt(np.mean(e**2)))
        allerr.append(e)
    e = np.concatenate(allerr) if allerr else np.zeros(0)
    return {
        "rms_px": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
        "max_px": float(np.abs(e).max()) if e.size else float("nan"),
        "corners": int(e.size),
        "views": per_view,
    }


def _r(x, n=4):
    return float(round(float(x), n))


def summary(result, intrinsics: dict, *, board: str = "") -> dict:
    """The report's figures as a JSON-ready dict.

    Parameters
    ----------
    result : capture.extrinsics.RigCalibration
    intrinsics : dict camera -> capture.intrinsics.Intrinsics
        The per-camera stage (its rejected views and per-camera RMS).
    board : str
        The board spec, recorded.
    """
    rig = result.rig
    cams = {}
    for n, c in rig.cameras.items():
        it = intrinsics[n]
        rej = dict(it.rejected)
        for (cam, v), why in result.rejected.items():
            if cam == n:
                rej[v] = why
        cams[n] = {
            "size": list(c.size),
            "K": np.round(c.K, 6).tolist(),
            "dist": np.round(c.dist, 8).tolist(),
            "rms_px": _r(result.camera_rms_px[n]),
            "intrinsics_only_rms_px": _r(it.rms_px),
            "focal_std_px": [_r(s) for s in result.std.get("focal_px", {}).get(n, [])],
            "principal_point_std_px": [_r(s) for s in result.std.get("principal_point_px", {}).get(n, [])],
            "views_used": sorted(v for (cam, v) in result.residuals if cam == n),
            "view_rms_px": {v: _r(e) for (cam, v), e in sorted(result.view_rms_px.items()) if cam == n},
            "views_rejected": [{"view": v, "reason": why} for v, why in sorted(rej.items())],
            "corners_dropped": {v: k for v, k in sorted(it.dropped_corners.items())},
            "k3": getattr(it, "k3_note", ""),
            "coverage": image_coverage(
                np.concatenate([o[1] for (cam, _), o in result.observations.items() if cam == n] or [np.zeros((0, 2))]),
                c.size),
            "R": np.round(c.R, 9).tolist(),
            "t_mm": np.round(c.t, 6).tolist(),
        }
    pairs = {}
    for a, b in rig.pairs:
        ep = epipolar_errors(rig, (a, b), result.observations)
        R, T = relative_pose(rig[a], rig[b])
        pairs[f"{a}/{b}"] = {
            "rms_px": _r(result.pair_rms_px[(a, b)]),
            "baseline_mm": _r(np.linalg.norm(T), 5),
            "baseline_std_mm": _r(result.std.get("baseline_mm", {}).get((a, b), float("nan")), 5),
            "epipolar_rms_px": _r(ep["rms_px"]),
            "epipolar_max_px": _r(ep["max_px"]),
            "epipolar_corners": ep["corners"],
            "epipolar_view_rms_px": {v: _r(e) for v, e in ep["views"].items()},
            "R": np.round(R, 9).tolist(),
            "T_mm": np.round(T, 6).tolist(),
        }
    rejected = [{"camera": n, **r} for n, c in cams.items() for r in c["views_rejected"]]
    return {
        "board": board,
        "rig_frame": result.frame,
        "rms_px": _r(result.rms_px),
        "observations": int(sum(len(r) for r in result.residuals.values())),
        "cameras": cams,
        "pairs": pairs,
        "rejected": rejected,
        "chessboard_views_turned": sorted(f"{c}/{v}" for c, v in result.flips),
        "warnings": coverage_warnings(cams),
    }


def camera_figure(path, name: str, size, observations: dict, residuals: dict, *, scale: float | None = None) -> None:
    """PNG of one camera's corner coverage and residual vectors.

    Parameters
    ----------
    path : path
        PNG to write (atomically).
    name : str
    size : (w, h)
    observations, residuals : dict (camera, view) -> arrays
        Only ``name``'s entries are drawn.
    scale : float, optional
        Residual magnification (default: so that the 95th percentile residual
        is drawn 3 % of the image width long).
    """
    import matplotlib  # lazy: Matplotlib takes ~0.5 s to load and only the report draws

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted(k for k in observations if k[0] == name and k in residuals)
    w, h = size
    fig, ax = plt.subplots(figsize=(8, 8 * h / w + 0.6), dpi=110)
    cmap = plt.get_cmap("viridis", max(len(keys), 1))
    allr = np.concatenate([residuals[k] for k in keys]) if keys else np.zeros((0, 2))
    norms = np.linalg.norm(allr, axis=1)
    if scale is None:
        p95 = float(np.percentile(norms, 95)) if norms.size else 1.0
        scale = 0.03 * w / max(p95, 1e-6)
    # coverage cells without a corner, shaded (corner cells in a stronger tone)
    allxy = np.concatenate([observations[k][1] for k in keys]) if keys else np.zeros((0, 2))
    cov = image_coverage(allxy, size)
    gx, gy = cov["grid"]
    for iy in range(gy):
        for ix in range(gx):
            if cov["occupancy"][iy][ix] == 0:
                corner = (ix in (0, gx - 1)) and (iy in (0, gy - 1))
                ax.add_patch(plt.Rectangle((ix * w / gx, iy * h / gy), w / gx, h / gy, color="orange" if corner else "0.85",
                                           alpha=0.6 if corner else 0.5, lw=0, zorder=0))
    for i, k in enumerate(keys):
        xy = observations[k][1]
        r = residuals[k]
        ax.scatter(xy[:, 0], xy[:, 1], s=4, color=cmap(i), lw=0)
        ax.quiver(xy[:, 0], xy[:, 1], r[:, 0] * scale, -r[:, 1] * scale, angles="xy", scale_units="xy", scale=1,
                  color="crimson", width=0.0015)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    rms = float(np.sqrt(np.mean(norms**2))) if norms.size else float("nan")
    miss = cov["uncovered_image_corners"]
    ax.set_title(f"{name}: {len(keys)} views, {norms.size} corners, RMS {rms:.3f} px; residuals x{scale:.0f}\n"
                 f"coverage {cov['cells_pct']:.0f} % of cells, image corners {cov['image_corners_covered']}/4"
                 + (f" (uncovered, shaded: {', '.join(miss)})" if miss else ""), fontsize=9)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def rectified_figure(path, rig: Rig, pair, image_a, image_b, *, lines: int = 16) -> None:
    """PNG of one view of a pair rectified (``cv2.initUndistortRectifyMap`` + ``cv2.remap``), epipolar lines drawn."""
    import cv2  # lazy: OpenCV takes ~0.1 s to load; kept off `lipcap --help`

    rect = stereo_rectification(rig, pair, alpha=1.0)  # every source pixel kept in view
    ims = []
    for cam, img, R, P in ((rig[pair[0]], image_a, rect["R1"], rect["P1"]), (rig[pair[1]], image_b, rect["R2"], rect["P2"])):
        mx, my = cv2.initUndistortRectifyMap(cam.K, cam.dist, R, P, cam.size, cv2.CV_32FC1)
        ims.append(cv2.cvtColor(cv2.remap(img, mx, my, cv2.INTER_LINEAR), cv2.COLOR_GRAY2BGR))
    if rect["vertical"]:
        h = min(i.shape[0] for i in ims)
        ims = [i[:h] for i in ims]
        out = np.concatenate(ims, axis=1)
        for x in np.linspace(0, ims[0].shape[1], lines + 2)[1:-1].astype(int):
            for off in (0, ims[0].shape[1]):
                cv2.line(out, (x + off, 0), (x + off, h - 1), (0, 200, 0), 1)
    else:
        w = min(i.shape[1] for i in ims)
        ims = [i[:, :w] for i in ims]
        out = np.concatenate(ims, axis=1)
        for y in np.linspace(0, out.shape[0], lines + 2)[1:-1].astype(int):
            cv2.line(out, (0, y), (out.shape[1] - 1, y), (0, 200, 0), 1)
    with atomic_path(path) as tmp:
        cv2.imwrite(str(tmp), out)


def write_report(folder, result, intrinsics: dict, *, board: str = "", images: dict | None = None,
                 overwrite: bool = False) -> dict:
    """Write the report folder (replaced atomically as a whole) and return its summary.

    ``images``: optional dict camera -> {view: path} for the rectified-pair figures.
    """
    s = summary(result, intrinsics, board=board)
    with atomic_dir(folder, artefact="calibration report", overwrite=overwrite) as tmp:
        tmp = Path(tmp)
        save_json(tmp / "calibration.json", s)
        for n, c in result.rig.cameras.items():
            camera_figure(tmp / f"{n}.png", n, c.size, result.observations, result.residuals)
        if images:
            for a, b in result.rig.pairs:
                ep = s["pairs"][f"{a}/{b}"]["epipolar_view_rms_px"]
                if not ep:
                    continue
                v = max(ep, key=lambda v: len(result.observations[(a, v)][0]) + len(result.observations[(b, v)][0]))
                if v in images.get(a, {}) and v in images.get(b, {}):
                    rectified_figure(tmp / f"rectified_{a}_{b}.png", result.rig, (a, b),
                                     read_gray(images[a][v]), read_gray(images[b][v]))
    return s
