"""The manifold panel: the training task space's first three dimensions, coloured by density, and the current point.

The model folder is read by the one reader of a manifold model,
:meth:`manifold.ManifoldModel.load` (every file checked); the panel uses its
task space ``Y_``, states ``labels_``, ``frame_sentence_`` and the recorded
provenance ``sources_`` (compared with the shown sequence's path, never
read). The current frame's point comes from

1. the shown sequence's own ``extras/y.npy`` (a synthesis output's
   task-space trajectory), when its width matches ``Y``'s; else
2. the model's rows of that sequence, when it is one of the model's
   ``sources`` (matched by path, else by folder name) with the same number
   of frames;
3. otherwise there is no point, and the panel says why.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from lipcap.errors import LipcapError
from viewer.scene import add_label

__all__ = ["knn_log_density", "load_manifold", "trajectory_for", "ManifoldView"]


def knn_log_density(points, *, k: int = 16, sample: int | None = 20000, seed: int = 0) -> np.ndarray:
    """Log of the k-nearest-neighbour density estimate at each point.

    Parameters
    ----------
    points : array [N, d]
    k : int, keyword-only
        Neighbours (the point itself excluded).
    sample : int or None, keyword-only
        Estimate from at most this many reference points (chosen at random,
        with ``seed``); densities are relative, so a subsample keeps the
        picture and bounds the cost.

    Returns
    -------
    ndarray [N] float64
        ``log(k / (N_ref * V_d * r_k^d))`` with ``r_k`` the distance to the
        k-th neighbour among the reference points.

    Notes
    -----
    A k-NN estimate adapts its bandwidth to the local spread, which suits a
    manifold with dense clusters (held vowels, closures) and sparse
    transitions; a single-bandwidth kernel would either blur the clusters
    or break the transitions into dots. Neighbours come from scikit-learn's
    KD-tree, ``O(N log N)``.

    References
    ----------
    D. O. Loftsgaarden and C. P. Quesenberry, "A nonparametric estimate of a
    multivariate density function", Ann. Math. Statist. 36 (1965).
    """
    # lazy: scikit-learn and scipy.special take ~0.5 s to load; only a manifold panel needs them
    from scipy.special import gammaln
    from sklearn.neighbors import NearestNeighbors

    X = np.asarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] == 0:
        raise ValueError(f"points must be [N, d] with N > 0, got {X.shape}")
    n, d = X.shape
    ref = X
    if sample is not None and n > sample:
        ref = X[np.random.default_rng(seed).choice(n, sample, replace=False)]
    kk = int(min(k, ref.shape[0] - 1))
    if kk < 1:
        return np.zeros(n)
    nn = NearestNeighbors(n_neighbors=kk + 1).fit(ref)
    dist, _ = nn.kneighbors(X)
    # Where X is the reference set, column 0 is the point itself; otherwise the
    # (k+1)-th neighbour is used, a negligible bias for a picture.
    r = np.maximum(dist[:, kk], 1e-12)
    log_unit_ball = (d / 2) * np.log(np.pi) - gammaln(d / 2 + 1)
    return np.log(kk) - np.log(ref.shape[0]) - log_unit_ball - d * np.log(r)


def load_manifold(path) -> dict:
    """Read a manifold model folder for the panel (:meth:`manifold.ManifoldModel.load`).

    Returns
    -------
    dict
        ``model`` (the :class:`~manifold.ManifoldModel`), ``Y`` [N, dY]
        float32, ``labels`` [N], ``frame_sentence`` [N], ``sources`` (list of
        ``(path, start, stop)``, the provenance recorded at build time),
        ``path``.

    Raises
    ------
    LipcapError
        One line naming the file and what is wrong, or that ``Y`` has fewer
        than the three dimensions shown.
    """
    from manifold.model import ManifoldModel  # lazy: NumPy-heavy, kept out of ``lipcap --help``

    path = Path(path)
    m = ManifoldModel.load(path)
    if m.Y_.shape[1] < 3:
        raise LipcapError(f"{path / 'Y.npy'}: has {m.Y_.shape[1]} dimensions, the panel shows three")
    return {"path": path, "model": m, "Y": m.Y_, "labels": m.labels_, "frame_sentence": m.frame_sentence_,
            "sources": [(r["path"], r["start"], r["stop"]) for r in m.sources_]}


def _same_path(a, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def trajectory_for(seq, model: dict):
    """The task-space trajectory of ``seq`` in the model's space, one row per frame.

    Returns
    -------
    traj : ndarray [n_frames, dY] or None
    status : str
        Where the points come from, or why there are none.
    """
    Y = model["Y"]
    if "y" in seq.extras():
        y = seq.extra("y", mmap=False)
        if y.ndim == 2 and y.shape[1] == Y.shape[1]:
            return np.asarray(y, dtype=np.float32), f"{seq.path.name}/extras/y.npy"
        return None, (
            f"{seq.path / 'extras' / 'y.npy'} has {y.shape[1] if y.ndim == 2 else '?'} dimensions, "
            f"the model {Y.shape[1]}: the current point cannot be shown"
        )
    ranges = model["sources"]
    # the source path recorded at build time (absolute); else the one source of the same folder name
    match = [r for r in ranges if _same_path(r[0], seq.path)]
    how = ""
    if not match:
        match = [r for r in ranges if Path(r[0]).name == seq.path.name and r[2] - r[1] == seq.n_frames]
        match = match if len(match) == 1 else []
        how = " (source matched by folder name)"
    if match:
        src, start, stop = match[0]
        if stop - start != seq.n_frames or stop > Y.shape[0]:
            return None, (
                f"{seq.path}: the model holds {stop - start} rows of it, the sequence has {seq.n_frames} frames: "
                "the current point cannot be shown"
            )
        return np.asarray(Y[start:stop], dtype=np.float32), f"model rows {start}:{stop}{how}"
    return None, (
        f"{seq.path.name} has no extras/y.npy and is not one of the model's sources: the current point cannot be shown"
    )


class ManifoldView:
    """The manifold panel of a :class:`viewer.scene.Scene`.

    Parameters
    ----------
    model : dict
        From :func:`load_manifold`.
    trajectory : ndarray [n_frames, dY] or None
        The shown sequence's points (see :func:`trajectory_for`).
    status : str
    max_points : int, keyword-only
        Training points drawn (an even subsample beyond this).
    trail : int, keyword-only
        Frames of the trajectory drawn behind the point (0.5 s at 60 Hz).

    Attributes
    ----------
    has_point : bool
    status : str
    """

    def __init__(self, model: dict, trajectory, status: str, *, max_points: int = 30000, trail: int = 30):
        self.model = model
        self.trail = max(2, int(trail))
        self._trail = None
        Y = np.asarray(model["Y"][:, :3], dtype=np.float32)
        step = max(1, int(np.ceil(Y.shape[0] / max_points)))
        self.cloud = np.ascontiguousarray(Y[::step])
        self.log_density = knn_log_density(self.cloud).astype(np.float32)
        self.trajectory = None if trajectory is None else np.ascontiguousarray(trajectory[:, :3], dtype=np.float32)
        self.status = status
        self._marker = None
        self._text = None

    @property
    def has_point(self) -> bool:
        return self.trajectory is not None

    @classmethod
    def from_model(cls, path, seq, **kwargs) -> "ManifoldView":
        model = load_manifold(path)
        traj, status = trajectory_for(seq, model)
        return cls(model, traj, status, **kwargs)

    def add_to(self, plotter, *, font_size: int = 10) -> None:
        """Add the cloud, the trajectory and the moving point to the plotter's active panel."""
        import pyvista as pv  # lazy: pyvista and VTK take about a second to load

        cloud = pv.PolyData(self.cloud.astype(np.float64))
        cloud.point_data["log density"] = self.log_density
        lo, hi = np.percentile(self.log_density, [2, 98])
        plotter.add_mesh(
            cloud, scalars="log density", cmap="viridis", clim=(float(lo), float(max(hi, lo + 1e-6))),
            point_size=3, render_points_as_spheres=False, show_scalar_bar=False,
        )
        bar = plotter.add_scalar_bar(title="log density", n_labels=3, fmt="%.1f", vertical=True, position_x=0.76,
                                     position_y=0.15, width=0.22, height=0.6, title_font_size=font_size,
                                     label_font_size=font_size, unconstrained_font_size=True)
        bar.SetBarRatio(0.2)  # a thin bar in a box wide enough for its title
        extent = float(np.linalg.norm(self.cloud.max(0) - self.cloud.min(0))) or 1.0
        if self.trajectory is not None:
            t = self.trajectory.astype(np.float64)
            if len(t) > 1:
                # the last `trail` frames up to the current one: a fixed-size line updated in place
                self._trail = pv.lines_from_points(np.repeat(t[:1], min(self.trail, len(t)), axis=0))
                plotter.add_mesh(self._trail, color="white", line_width=2.0)
            sphere = pv.Sphere(radius=0.025 * extent, center=(0, 0, 0), theta_resolution=16, phi_resolution=12)
            self._marker = plotter.add_mesh(sphere, color=(1.0, 0.25, 0.2), smooth_shading=True)
            self._marker.SetPosition(*t[0])
        add_label(plotter, "manifold: Y, dimensions 1-3", "upper_left", font_size=font_size)
        self._text = add_label(plotter, self.status, "lower_left", font_size=max(8, font_size - 2))
        plotter.view_isometric()
        plotter.reset_camera()
        plotter.camera.zoom(0.8)  # leave the right edge to the colour bar

    def point(self, frame: int):
        if self.trajectory is None:
            return None
        return self.trajectory[int(min(max(frame, 0), len(self.trajectory) - 1))]

    def set_frame(self, frame: int) -> None:
        """Move the point (and its trail) to the shown sequence's frame ``frame`` (no new actors)."""
        if self._marker is None:
            return
        j = int(min(max(frame, 0), len(self.trajectory) - 1))
        self._marker.SetPosition(*self.trajectory[j].astype(float))
        if self._trail is not None:
            n = self._trail.n_points
            idx = np.clip(np.arange(j - n + 1, j + 1), 0, None)
            self._trail.points[:] = self.trajectory[idx]
            self._trail.GetPoints().Modified()
