"""PNG plots of synthesis: the paper's Fig. 3 and the methods side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_path

__all__ = ["plot_fig3", "plot_methods"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig3(trajectories, out_dir, *, method="paper", n=4):
    """Original (black) vs generated (red) trajectory in the first two dimensions of Y.

    Circles mark the phone mid-points (the targets), labelled with the phone,
    as in the paper's Fig. 3. One PNG per sentence, ``fig3_<method>_<id>.png``.

    Returns
    -------
    list of Path
    """
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for tr in trajectories[:n]:
        yt = tr["y_true"]
        yg = tr["y"].get(method)
        if yg is None:
            continue
        tg = tr["targets"]
        fig, ax = plt.subplots(figsize=(6, 5), dpi=110)
        ax.plot(yt[:, 0], yt[:, 1], "k-", lw=1.2, label="original")
        ax.plot(yg[:, 0], yg[:, 1], "r-", lw=1.2, label=f"generated ({method})")
        ax.plot(yt[tg.frames, 0], yt[tg.frames, 1], "o", mfc="none", mec="b", ms=7, label="phone mid-points")
        for f, lab in zip(tg.frames, tg.labels):
            ax.annotate(lab, (yt[f, 0], yt[f, 1]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel("Y1")
        ax.set_ylabel("Y2")
        ax.set_title(f"{tr['id']}: trajectory in the first two dimensions of Y")
        ax.legend(fontsize=8, loc="best")
        fig.tight_layout()
        p = out_dir / f"fig3_{method}_{tr['id']}.png"
        with atomic_path(p) as tmp:
            fig.savefig(tmp)
        plt.close(fig)
        paths.append(p)
    return paths


def plot_methods(report, out_dir):
    """Bar chart of lip vertex error and Y-trajectory error per method (``methods.png``)."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = list(report)
    lve = [report[m]["lve_mm"] for m in names]
    ye = [report[m]["y_trajectory_error"] if report[m]["y_trajectory_error"] is not None else np.nan for m in names]
    fig, axs = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    axs[0].bar(names, lve, color="tab:red")
    axs[0].set_ylabel("lip vertex error (mm, mean over frames of max over lip vertices)")
    axs[1].bar(names, ye, color="tab:blue")
    axs[1].set_ylabel("trajectory error in Y[:3]")
    for a in axs:
        a.tick_params(axis="x", rotation=45)
    fig.tight_layout()
    p = out_dir / "methods.png"
    with atomic_path(p) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return p
