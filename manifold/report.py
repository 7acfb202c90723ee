"""Figures like the paper's (PNG, matplotlib Agg) and ``summary.json`` for a fitted model.

=====================  =====================================================
``scree.png``          residual variance of X and Y by number of components
                       (the paper's Fig. 1b)
``manifold.png``       Y in its first three dimensions coloured by density,
                       with S, V, the zero-velocity plane and one trajectory
                       (Fig. 2a)
``geodesics.png``      directed geodesic distances (future and past) from an
                       opening, a zero-velocity and a closing state (Fig. 2b)
``lip_shapes.png``     lip shapes of frames ordered along S (Fig. 2c)
``bilabials.png``      /p b m/ mid-points with 2-s.d. ellipses (Fig. 4)
``summary.json``       every figure quoted in numbers
=====================  =====================================================
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_dir, atomic_path, save_json
from lipcap.outdir import check_output_folder
from lipcap.meshseq import MeshSequence

from .tangent import PHASE_NAMES, phase_agreement, true_phase_filters

__all__ = ["summarise", "write_report", "truth_agreement", "REPORT_ARTEFACT"]

REPORT_ARTEFACT = "manifold report"  # the kind recorded in the folder's manifest


def _sv(m, Y=None):
    Y = m.Y_[:, : m.state_dims].astype(np.float64) if Y is None else Y
    c = m.Y_[:, : m.state_dims].astype(np.float64).mean(0)
    return (Y - c) @ m.S_, (Y - c) @ m.V_


def truth_agreement(m, *, speed_threshold=10.0, accel_threshold=200.0):
    """Phase agreement against the sources' true aperture (``extras/aperture_mm`` and ``phase``).

    Returns None if a source has no such extras.
    """
    ap, ph = [], []
    for src in m.sources_:
        seq = MeshSequence(src["path"])
        if "aperture_mm" not in seq.extras():
            return None
        ap.append(np.asarray(seq.extra("aperture_mm"), np.float64).reshape(seq.n_frames))
        if "phase" in seq.extras():
            ph.append(np.asarray(seq.extra("phase")).reshape(seq.n_frames).astype(np.int64))
    ap = np.concatenate(ap)
    fast, fa, speed, accel = true_phase_filters(ap, m.frame_sentence_, fps=m.fps_, speed_threshold=speed_threshold,
                                                accel_threshold=accel_threshold)
    if len(ph) == len(m.sources_):
        true = np.concatenate(ph)
    else:
        true = np.where(speed > 0, np.where(accel > 0, 0, 1), np.where(accel < 0, 2, 3))
    oc, fw = phase_agreement(m.phases_, true, fast, fa)
    return {"open_close": oc, "four_way": fw, "speed_threshold_mm_s": speed_threshold,
            "accel_threshold_mm_s2": accel_threshold, "frames_fast": int(fast.sum()), "frames_fast_and_accel": int(fa.sum())}


def _pick_states(m):
    """An opening, a zero-velocity and a closing state (by the mean opening velocity of their frames)."""
    shape, vel = m.opening_coordinates(m.Fx_)
    K = m.centers_.shape[0]
    cnt = np.bincount(m.labels_, minlength=K).astype(float)
    mv = np.bincount(m.labels_, weights=vel, minlength=K) / np.maximum(cnt, 1)
    ms = np.bincount(m.labels_, weights=shape, minlength=K) / np.maximum(cnt, 1)
    ok = cnt > 0
    opening = int(np.flatnonzero(ok)[np.argmax(mv[ok])])
    closing = int(np.flatnonzero(ok)[np.argmin(mv[ok])])
    # zero velocity: smallest |velocity| among states of middling opening
    mid = ok & (np.abs(ms - np.median(ms[ok])) <= np.percentile(np.abs(ms[ok] - np.median(ms[ok])), 50))
    zero = int(np.flatnonzero(mid)[np.argmin(np.abs(mv[mid]))])
    return {"opening": opening, "zero_velocity": zero, "closing": closing}


def summarise(m, *, truth: bool = False) -> dict:
    """Every number the figures show, as a JSON-ready dict."""
    K = m.centers_.shape[0]
    counts = np.asarray(m.transition_counts_)
    A = np.asarray(m.adjacency_) != 0
    off = A & ~np.eye(K, dtype=bool)
    fut = m.geodesics(direction="future")
    finite = np.isfinite(fut) & ~np.eye(K, dtype=bool)
    phases = np.asarray(m.phases_)
    s = {
        "frames": m.n_frames_,
        "coordinates": 3 * m.n_vertices_,
        "sentences": len(m.sentence_ids_),
        "stabilise_residual_mm": {"mean": float(np.mean(m.stabilise_residual_mm_)), "max": float(np.max(m.stabilise_residual_mm_))},
        "x_components": int(m.components_.shape[0]),
        "n_x": int(m.n_x_),
        "x_variance_ratio": np.asarray(m.explained_variance_ratio_).tolist(),
        "x_variance_first10": float(np.sum(m.explained_variance_ratio_[:10])),
        "x_variance_first30": float(np.sum(m.explained_variance_ratio_[:30])),
        "x_recovered_first10": float(np.sum(m.recovered_variance_ratio_[:10])),
        "x_recovered_first30": float(np.sum(m.recovered_variance_ratio_[:30])),
        "alpha": m.alpha_,
        "beta": m.beta_,
        "task_space_method": m._ts.method,
        "landmarks": None if m._ts.landmark_index_ is None else int(m._ts.landmark_index_.size),
        "y_variance_ratio": np.asarray(m.y_variance_ratio_).tolist(),
        "y_variance_first3": float(np.sum(m.y_variance_ratio_[:3])),
        "y_recovered_first3": float(np.sum(m.y_recovered_ratio_[:3])),
        "states": int(K),
        "transitions": int(counts.sum()),
        "self_transition_fraction": float(np.trace(counts) / max(counts.sum(), 1)),
        "adjacency_edges_between_states": int(off.sum()),
        "mean_out_degree": float(off.sum(1).mean()),
        "reachable_state_pairs_fraction": float(finite.sum() / max(K * (K - 1), 1)),
        "max_finite_geodesic": float(fut[finite].max()) if finite.any() else None,
        "geodesic_sources": _pick_states(m),
        "S": np.asarray(m.S_).tolist(),
        "V": np.asarray(m.V_).tolist(),
        "zero_velocity_plane": {"normal": np.asarray(m.zero_velocity_plane_["normal"]).tolist(),
                                "offset": float(m.zero_velocity_plane_["offset"])},
        "linear_fit_r2": m.direction_r2_,
        "phase_fractions": {name: float(np.mean(phases == i)) for i, name in enumerate(PHASE_NAMES)},
        "phase_unmoving_fraction": float(np.mean(phases < 0)),
        "phone_midpoints": len(m.phone_labels_),
        "phone_counts": m.phone_counts_,
        "phone_means": {k: np.asarray(v).tolist() for k, v in m.phone_means_.items()},
        "bilabials": m.bilabial_,
        "build_timings_seconds": m.timings_,
    }
    if truth:
        s["phase_agreement"] = truth_agreement(m)
    return s


def _savefig(fig, path):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")


def _density(P, max_fit=4000, seed=0):
    from scipy.stats import gaussian_kde

    rng = np.random.default_rng(seed)
    fit = P if P.shape[0] <= max_fit else P[rng.choice(P.shape[0], max_fit, replace=False)]
    try:
        return gaussian_kde(fit.T)(P.T)
    except np.linalg.LinAlgError:  # degenerate cloud
        return np.ones(P.shape[0])


def _ellipse(ax, mean, cov, **kw):
    from matplotlib.patches import Ellipse

    w, V = np.linalg.eigh(np.asarray(cov, float))
    w = np.maximum(w, 0)
    ang = np.degrees(np.arctan2(V[1, -1], V[0, -1]))
    ax.add_patch(Ellipse(mean, 2 * 2 * np.sqrt(w[-1]), 2 * 2 * np.sqrt(w[0]), angle=ang, fill=False, **kw))


def write_report(m, out, *, truth: bool = False, max_points: int = 8000, overwrite: bool = False) -> dict:
    """Write the figures and ``summary.json`` as the report folder ``out``; returns the summary.

    The folder is published whole, and replaces only an earlier report
    (:func:`lipcap.atomic.atomic_dir`); ``overwrite`` writes into any folder,
    replacing only lipcap's own files there.
    """
    out = check_output_folder(out, "the report")
    with atomic_dir(out, artefact=REPORT_ARTEFACT, overwrite=overwrite) as tmp:
        return _write_figures(m, tmp, truth=truth, max_points=max_points)


def _write_figures(m, out: Path, *, truth: bool, max_points: int) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = summarise(m, truth=truth)
    Y = m.Y_[:, : max(3, m.state_dims)].astype(np.float64)
    rng = np.random.default_rng(0)
    sel = np.sort(rng.choice(Y.shape[0], min(max_points, Y.shape[0]), replace=False))
    summary["figures"] = [
        _fig_scree(plt, m, out),
        _fig_manifold(plt, m, out, Y, sel),
        _fig_geodesics(plt, m, out, sel, summary["geodesic_sources"]),
        _fig_lip_shapes(plt, m, out),
        _fig_bilabials(plt, m, out, sel),
    ]
    save_json(out / "summary.json", summary)
    return summary


def _fig_scree(plt, m, out) -> str:
    """Fig. 1b: residual variance of X and Y (``scree.png``)."""
    # -- Fig. 1b: scree
    fig, ax = plt.subplots(figsize=(6, 4))
    rx = 1 - np.cumsum(m.explained_variance_ratio_)
    ry = 1 - np.cumsum(m.y_variance_ratio_)
    ax.semilogy(np.arange(1, rx.size + 1), np.maximum(rx, 1e-12), "b.-", label="X (PCA of F)")
    ax.semilogy(np.arange(1, ry.size + 1), np.maximum(ry, 1e-12), "r.-", label="Y (PCA of D)")
    ax.axvline(m.n_x_, color="b", ls=":", lw=1, label=f"n_x = {m.n_x_}")
    ax.set_xlabel("components")
    ax.set_ylabel("residual variance fraction")
    ax.set_title("Residual variance: X and the task space Y")
    ax.legend()
    _savefig(fig, out / "scree.png")
    plt.close(fig)
    return "scree.png"


def _fig_manifold(plt, m, out, Y, sel) -> str:
    """Fig. 2a: Y in three dimensions by density, S, V, the zero-velocity plane (``manifold.png``)."""
    # -- Fig. 2a: the manifold
    d = m.state_dims
    P = Y[sel, :3]
    dens = _density(P)
    fig = plt.figure(figsize=(12, 9))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    ax3.scatter(P[:, 0], P[:, 1], P[:, 2], c=dens, cmap="jet", s=2, alpha=0.6)
    c = m.Y_[:, :3].astype(np.float64).mean(0)
    scale = 0.5 * np.ptp(P, axis=0).max()
    if d >= 3:
        for vec, col, name in ((m.S_, "k", "S"), (m.V_, "m", "V")):
            ax3.quiver(*c, *(scale * vec[:3]), color=col, lw=2)
            ax3.text(*(c + 1.1 * scale * vec[:3]), name, color=col)
        # zero-velocity plane: normal . y = offset, drawn over the cloud's extent
        n, o = np.asarray(m.zero_velocity_plane_["normal"])[:3], m.zero_velocity_plane_["offset"]
        a = np.linalg.svd(np.eye(3) - np.outer(n, n))[0][:, :2]
        p0 = c + (o - n @ c) * n
        uu, vv = np.meshgrid(np.linspace(-scale, scale, 2), np.linspace(-scale, scale, 2))
        Pl = p0[:, None, None] + a[:, 0, None, None] * uu + a[:, 1, None, None] * vv
        ax3.plot_surface(Pl[0], Pl[1], Pl[2], alpha=0.15, color="grey")
    first = np.flatnonzero(m.frame_sentence_ == m.frame_sentence_[0])[:240]
    ax3.plot(*Y[first, :3].T, "k-", lw=0.8)
    ax3.set_xlabel("Y1")
    ax3.set_ylabel("Y2")
    ax3.set_zlabel("Y3")
    ax3.set_title("M in the first three dimensions of Y")
    for k, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
        ax = fig.add_subplot(2, 2, k + 2)
        dd = _density(P[:, [i, j]])
        ax.scatter(P[:, i], P[:, j], c=dd, cmap="jet", s=2)
        ax.plot(Y[first, i], Y[first, j], "k-", lw=0.7)
        ax.set_xlabel(f"Y{i + 1}")
        ax.set_ylabel(f"Y{j + 1}")
    fig.suptitle("Visual speech manifold: density (red dense, blue sparse), S, V, zero-velocity plane, one trajectory")
    _savefig(fig, out / "manifold.png")
    plt.close(fig)
    return "manifold.png"


def _fig_geodesics(plt, m, out, sel, sources) -> str:
    """Fig. 2b: directed geodesics from three states in the (S, V) plane (``geodesics.png``)."""
    # -- Fig. 2b: directed geodesics from three states, in the (S, V) plane
    d = m.state_dims
    cs, cv = _sv(m, m.centers_[:, :d].astype(np.float64))
    fs, fv = _sv(m)
    fig, axes = plt.subplots(2, 3, figsize=(14, 8), sharex=True, sharey=True)
    for col, (name, st) in enumerate(sources.items()):
        for row, direction in enumerate(("future", "past")):
            ax = axes[row, col]
            g = m.geodesics(st, direction=direction).ravel()
            gm = np.where(np.isfinite(g), g, np.nan)
            ax.scatter(fs[sel], fv[sel], s=1, c="0.85")
            sc = ax.scatter(cs, cv, c=gm, cmap="jet_r", s=25, edgecolors="none")
            ax.plot(cs[st], cv[st], "k*", ms=14)
            ax.axhline((m.zero_velocity_plane_["offset"] - m.V_ @ m.Y_[:, :d].astype(np.float64).mean(0)), color="k", ls=":", lw=1)
            ax.set_title(f"{direction} from the {name.replace('_', ' ')} state {st}")
            fig.colorbar(sc, ax=ax, label="transitions")
            if row == 1:
                ax.set_xlabel("along S (shape)")
            if col == 0:
                ax.set_ylabel("along V (velocity)")
    fig.suptitle("Directed geodesic distances between states (red near, blue far); dotted: zero velocity")
    _savefig(fig, out / "geodesics.png")
    plt.close(fig)
    return "geodesics.png"


def _fig_lip_shapes(plt, m, out) -> str:
    """Fig. 2c: lip shapes of frames ordered along S (``lip_shapes.png``)."""
    # -- Fig. 2c: lip shapes ordered along S
    fs, _ = _sv(m)
    q = np.quantile(fs, np.linspace(0.02, 0.98, 8))
    pick = [int(np.argmin(np.abs(fs - v))) for v in q]
    shapes = m.frames(pick)  # rebuilt from their X coordinates: the model holds no training frames
    lips = m.groups_.get("lips", np.arange(m.n_vertices_))
    inner = m.groups_.get("inner_lips", np.zeros(0, np.int64))
    fig, axes = plt.subplots(1, len(pick), figsize=(2.2 * len(pick), 2.6), sharex=True, sharey=True)
    for ax, fr, i, v in zip(axes, shapes, pick, q):
        ax.scatter(fr[lips, 0], fr[lips, 1], s=2, c="r")
        if inner.size:
            ax.scatter(fr[inner, 0], fr[inner, 1], s=2, c="k")
        ax.set_aspect("equal")
        ax.set_title(f"S = {v:.2f}", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Lip shapes indexed by increasing S (training frames from X, front view)")
    _savefig(fig, out / "lip_shapes.png")
    plt.close(fig)
    return "lip_shapes.png"


def _fig_bilabials(plt, m, out, sel) -> str:
    """Fig. 4: /p b m/ mid-points with 2-s.d. ellipses (``bilabials.png``)."""
    # -- Fig. 4: bilabial clusters
    d = m.state_dims
    fs, fv = _sv(m)
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.scatter(fs[sel], fv[sel], s=1, c="0.85")
    frames = np.asarray(m.phone_frames_)
    labels = np.asarray(m.phone_labels_, dtype=object)
    for ph, col in (("b", "r"), ("p", "g"), ("m", "y")):
        idx = frames[labels == ph]
        if idx.size == 0:
            continue
        ax.scatter(fs[idx], fv[idx], s=8, c=col, label=f"/{ph}/ ({idx.size})", edgecolors="k", linewidths=0.2)
        if idx.size >= 3:
            mu = np.array([fs[idx].mean(), fv[idx].mean()])
            _ellipse(ax, mu, np.cov(np.c_[fs[idx], fv[idx]], rowvar=False), color=col, lw=2)
            ax.plot(*mu, "s", color=col, mec="k", ms=9)
    ax.axhline((m.zero_velocity_plane_["offset"] - m.V_ @ m.Y_[:, :d].astype(np.float64).mean(0)), color="k", ls=":", lw=1)
    ax.set_xlabel("along S (shape)")
    ax.set_ylabel("along V (velocity): opening above, closing below")
    ax.set_title("Bilabial mid-points on M; ellipses 2 s.d., squares means")
    ax.legend()
    _savefig(fig, out / "bilabials.png")
    plt.close(fig)
    return "bilabials.png"
