"""A PNG of one sentence of a synthetic-talker recording: trajectories, labels, phase portrait."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.atomic import atomic_path
from lipcap.errors import LipcapError

__all__ = ["plot_sentence"]

_PHASE_COLOURS = {-1: "0.75", 0: "tab:green", 1: "tab:olive", 2: "tab:red", 3: "tab:purple"}
_PHASE_NAMES = {-1: "still", 0: "opening, accelerating", 1: "opening, decelerating", 2: "closing, accelerating",
                3: "closing, decelerating"}


def plot_sentence(seq, path, *, sentence=0) -> Path:
    """Plot sentence ``sentence`` (index or id) of a mesh sequence written by :func:`sample_rigs.speech.generate`.

    Left: aperture (coloured by phase), upper-lip protrusion and the six
    articulatory parameters against time, with the phone labels. Right: the
    aperture's phase portrait (aperture against its velocity), where
    opening/closing gestures trace the elliptical loops of the paper's
    shape+velocity space.

    Returns
    -------
    pathlib.Path
        ``path`` (written atomically).
    """
    import matplotlib  # lazy: matplotlib takes ~0.5 s to load; only a plot needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if isinstance(sentence, str):
        s = seq.sentence(sentence)
    else:
        if not 0 <= int(sentence) < len(seq.sentences):
            raise LipcapError(f"{seq.path}: no sentence {sentence} (it has {len(seq.sentences)})")
        s = seq.sentences[int(sentence)]
    ap = np.asarray(seq.extra("aperture_mm")[s.slice], float)
    pr = np.asarray(seq.extra("protrusion_mm")[s.slice], float)
    P = np.asarray(seq.extra("params")[s.slice], float)
    ph = np.asarray(seq.extra("phase")[s.slice])
    t = np.arange(s.frames) / seq.fps
    v = np.gradient(ap) * seq.fps
    fig = plt.figure(figsize=(15, 7.5))
    gs = fig.add_gridspec(3, 3)
    a0 = fig.add_subplot(gs[0, :2])
    a1 = fig.add_subplot(gs[1, :2], sharex=a0)
    a2 = fig.add_subplot(gs[2, :2], sharex=a0)
    a3 = fig.add_subplot(gs[:, 2])
    for k, c in _PHASE_COLOURS.items():
        m = ph == k
        a0.scatter(t[m], ap[m], s=6, color=c, label=_PHASE_NAMES[k])
        a3.scatter(ap[m], v[m], s=6, color=c)
    a0.plot(t, ap, color="k", lw=0.5)
    a3.plot(ap, v, color="k", lw=0.4)
    a0.set_ylabel("inner-lip aperture (mm)")
    a3.legend(*a0.get_legend_handles_labels(), fontsize=7, loc="lower right", markerscale=2)
    a1.plot(t, pr, color="tab:blue")
    a1.set_ylabel("upper-lip protrusion (mm)")
    for j, name in enumerate(seq.meta.get("param_names", [f"p{j}" for j in range(P.shape[1])])):
        a2.plot(t, P[:, j], lw=1, label=name)
    a2.legend(fontsize=7, ncol=3, loc="upper right")
    a2.set_ylabel("parameters (deg, mm)")
    a2.set_xlabel("time (s)")
    top = ap.max() * 1.08 + 0.5
    for p in seq.phones(s.id):
        for ax in (a0, a1, a2):
            ax.axvline(p.start, color="0.85", lw=0.6, zorder=0)
        a0.text(p.mid, top, p.label, ha="center", va="bottom", fontsize=7)
    a0.set_ylim(-0.5, top * 1.12)
    a0.set_title(f"{s.id}: {s.text}", fontsize=10)
    a3.axhline(0, color="0.6", lw=0.6)
    a3.set_xlabel("aperture (mm)")
    a3.set_ylabel("aperture velocity (mm/s)")
    a3.set_title("phase portrait")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return path
