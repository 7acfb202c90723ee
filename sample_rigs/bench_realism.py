"""What each realism effect costs the reconstruction: accuracy with one effect on at a time.

:func:`effects_costs` renders the same talking-face motion once per setting
(every effect off, each one alone at its default, all on), reconstructs it
with the speckle matcher and with OpenCV's StereoSGBM, and reports the depth
errors of both against the rendered truth (a benchmark: it reads ``truth/``).
``python -m sample_rigs.bench_realism --json`` prints it.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["effects_costs", "take_accuracy", "FLOORS"]

#: what reconstruction must keep on a real-capture render (full resolution)
FLOORS = {"median_abs_depth_error_mm": 0.1, "rms_depth_error_mm": 0.3, "completeness": 0.95, "rms_ratio_to_sgbm": 0.5}


def take_accuracy(take, frames, matcher: str = "ours") -> dict:
    """Depth errors of one matcher on a rendered take's first ``frames`` frames, against its truth.

    Each pair's reference camera's depth map is compared with the true depth
    where both cameras of the pair see the surface
    (:func:`capture.reconstruct.seen_by_both`).

    Returns
    -------
    dict
        ``median_abs_depth_error_mm``, ``rms_depth_error_mm``, ``completeness``, ``pixels``.
    """
    from capture.options import ReconstructOptions
    from capture.reconstruct import depth_errors, reconstruct_frame, seen_by_both
    from lipcap.atomic import load_npy
    from lipcap.rigfile import read_rig
    from lipcap.take import Take

    ws = Take(take)
    rig = read_rig(ws.truth.rig)  # judged against the rendered truth, so reconstructed with its rig
    method = {"ours": "zncc-sgm"}.get(matcher, matcher)
    depth_dir = f"bench_depth_{method}"
    errs = []
    for f in range(int(frames)):
        reconstruct_frame({"take": str(ws.root), "rig": str(ws.truth.rig), "frame": f, "save_depth": True,
                           "options": ReconstructOptions(method=method).to_dict(),
                           "out": f"bench_surfaces_{method}", "depth_out": depth_dir,
                           "confidence_out": depth_dir + "_confidence"})
        for a, b in rig.pairs:
            za = load_npy(ws.truth.depth(a, f))
            zb = load_npy(ws.truth.depth(b, f))
            m = seen_by_both(za, rig[a], zb, rig[b])
            z = load_npy(ws.depth_map(depth_dir, a, f))
            errs.append((z - za)[m])
    e = np.concatenate(errs)
    return depth_errors(e, np.zeros_like(e), np.ones(e.shape, bool))


def _settings(effects):
    from sample_rigs.realism import Realism

    out = {"off": Realism.off()}
    out.update({e: Realism.only(e) for e in effects})
    out["all"] = Realism()
    return out


def effects_costs(width: int = 1280, height: int = 1024, frames: int = 2, *, seed: int = 0, effects=None,
                  jobs: int | None = 1) -> dict:
    """Reconstruction accuracy with each realism effect on alone, all on and all off.

    Parameters
    ----------
    width, height : int
        IR image size (the floors of :data:`FLOORS` are for 1280 x 1024).
    frames : int
        Frames rendered and reconstructed per setting (at least 2: the motion
        blur needs a neighbouring frame, which every frame of a take has).
    seed : int
        The take's seed (motion, patterns, noise): the same for every setting.
    effects : iterable of str, optional
        Which effects to cost alone (default: all of ``Realism.EFFECTS``).
    jobs : int, optional
        Processes rendering the frames.

    Returns
    -------
    dict
        ``width``, ``height``, ``frames``, ``floors`` and ``settings``: for
        ``off``, each effect and ``all``, the matcher's
        ``median_abs_depth_error_mm``, ``rms_depth_error_mm``,
        ``completeness``, StereoSGBM's ``sgbm_rms_depth_error_mm``,
        ``rms_ratio_to_sgbm``, ``meets_floors`` (those of :data:`FLOORS`),
        ``render_seconds`` and ``realism`` (the settings rendered).
    """
    from sample_rigs.realism import Realism
    from sample_rigs.speech import generate
    from sample_rigs.take import render_take

    if int(frames) < 1:
        raise ValueError(f"frames must be at least 1, not {frames}")
    effects = list(Realism.EFFECTS if effects is None else effects)
    settings = _settings(effects)
    res = {"width": int(width), "height": int(height), "frames": int(frames), "floors": dict(FLOORS), "settings": {}}
    with tempfile.TemporaryDirectory(prefix="lipcap-bench-realism-") as tmp:
        tmp = Path(tmp)
        seconds = int(frames) / 60.0
        mesh = generate(tmp / "motion", seconds=seconds + 1 / 60.0, seed=seed, progress=False)
        for name, realism in settings.items():
            take = tmp / f"take_{name}"
            t0 = time.perf_counter()
            render_take(take, seconds=seconds, width=width, height=height, seed=seed, mesh=mesh, jobs=jobs,
                        progress=False, realism=realism)
            t_render = time.perf_counter() - t0
            ours = take_accuracy(take, frames, "ours")
            sg = take_accuracy(take, frames, "sgbm")
            ratio = (ours["rms_depth_error_mm"] / sg["rms_depth_error_mm"]
                     if ours["rms_depth_error_mm"] is not None and sg["rms_depth_error_mm"] else None)
            row = {"median_abs_depth_error_mm": ours["median_abs_depth_error_mm"],
                   "rms_depth_error_mm": ours["rms_depth_error_mm"], "completeness": ours["completeness"],
                   "sgbm_rms_depth_error_mm": sg["rms_depth_error_mm"], "sgbm_completeness": sg["completeness"],
                   "rms_ratio_to_sgbm": ratio, "render_seconds": t_render,
                   "realism": {k: v for k, v in dataclasses.asdict(realism).items()}}
            row["meets_floors"] = bool(
                row["median_abs_depth_error_mm"] is not None and row["median_abs_depth_error_mm"] <= FLOORS["median_abs_depth_error_mm"]
                and row["rms_depth_error_mm"] <= FLOORS["rms_depth_error_mm"]
                and row["completeness"] >= FLOORS["completeness"]
                and ratio is not None and ratio <= FLOORS["rms_ratio_to_sgbm"])
            res["settings"][name] = row
    return res


def main(argv=None) -> int:
    """``python -m sample_rigs.bench_realism [--width W --height H --frames N] [--json]``."""
    from lipcap.benchutil import emit

    p = argparse.ArgumentParser(prog="python -m sample_rigs.bench_realism", description=effects_costs.__doc__.splitlines()[0])
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=1024)
    p.add_argument("--frames", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--effect", action="append", default=None, help="cost only this effect alone (repeatable)")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    emit(effects_costs(a.width, a.height, a.frames, seed=a.seed, effects=a.effect, jobs=a.jobs), a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
