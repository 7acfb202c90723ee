"""``lipcap bench generator``: speed, memory and ground-truth floors of the synthetic talker."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["run_bench"]

TIME_FLOOR_SECONDS = 120.0
MEMORY_FLOOR_MB = 2048.0


def _per_frame_baseline(model, params, pose):
    """The same frames evaluated one by one, the jaw rotated per vertex (no precomputed fields)."""
    from scipy.spatial.transform import Rotation

    from sample_rigs.articulation import CLOSE, JAW, PROTRUDE, RAISE, SPREAD, TUCK, jaw_weights

    face = model.face
    w = jaw_weights(face)
    h = face.landmarks["jaw_hinge"]
    F = model.fields_
    out = np.empty((len(params), face.n_vertices, 3))
    for i, (p, hp) in enumerate(zip(params, pose)):
        R = Rotation.from_rotvec([np.deg2rad(p[JAW]), 0.0, 0.0]).as_matrix()
        X = model.rest_ + w[:, None] * ((model.rest_ - h) @ R.T + h - model.rest_)
        for j, k in ((CLOSE, 2), (PROTRUDE, 3), (SPREAD, 4), (RAISE, 5), (TUCK, 6), (JAW, 7)):
            X = X + p[j] * F[k]
        Rh = Rotation.from_rotvec(hp[:3]).as_matrix()
        out[i] = X @ Rh.T + hp[3:]
    return out


def _floors(seq):
    from lipcap.phones import BILABIALS, LABIODENTALS
    from sample_rigs.articulation import OPEN_VOWELS, ROUNDED_VOWELS, SPREAD_VOWELS

    ap = np.asarray(seq.extra("aperture_mm"), float)
    pr = np.asarray(seq.extra("protrusion_mm"), float)
    mids: dict[str, list[int]] = {}
    for s in seq.sentences:
        for p in seq.phones(s.id):
            mids.setdefault(p.label, []).append(min(s.start + int(round(p.mid * seq.fps)), s.stop - 1))

    def frames(labels):
        return np.array([f for lab in labels for f in mids.get(lab, [])], int)

    bil, opn, rnd, spr, lab = (frames(x) for x in (BILABIALS, OPEN_VOWELS, ROUNDED_VOWELS, SPREAD_VOWELS, LABIODENTALS))
    speed = 0.0
    finite = True
    lips = seq.group("lips")
    for s in seq.sentences:
        for a in range(s.start, s.stop, 2048):
            b = min(s.stop, a + 2049)
            block = np.asarray(seq.vertices[a:b])
            finite &= bool(np.isfinite(block).all())
            if block.shape[0] > 1:
                speed = max(speed, float(np.linalg.norm(np.diff(block[:, lips], axis=0), axis=2).max() * seq.fps))
    return {
        "bilabial_midpoints": int(len(bil)),
        "bilabial_max_gap_mm": float(ap[bil].max()) if len(bil) else None,
        "open_vowel_midpoints": int(len(opn)),
        "open_vowel_min_gap_mm": float(ap[opn].min()) if len(opn) else None,
        "rounded_protrusion_mean_mm": float(pr[rnd].mean()) if len(rnd) else None,
        "spread_protrusion_mean_mm": float(pr[spr].mean()) if len(spr) else None,
        "labiodental_midpoints": int(len(lab)),
        "labiodental_max_height_error_mm": _labiodental_error(seq, lab, ap),
        "max_lip_vertex_speed_mm_per_s": speed,
        "all_finite": finite,
        "phones_present": len(mids),
    }


def _labiodental_error(seq, frames, ap):
    """Largest |lower-lip height - incisal edge height| at /f v/ mid-points where the lips are apart, mm."""
    if not len(frames):
        return None
    from sample_rigs.articulation import LipModel
    from sample_rigs.face import build_face

    model = LipModel(build_face(n_vertices=seq.n_vertices))
    P = np.asarray(seq.extra("params"), float)[frames]
    err = np.abs(model.lower_lip_height(P))
    free = ap[frames] > 0.5
    return float(err[free].max()) if free.any() else None


def run_bench(*, minutes: float = 8.0, n_vertices: int = 4261, seed: int = 0, out=None) -> dict:
    """Generate a recording, time it, and check its ground-truth floors.

    Returns
    -------
    dict
        ``frames``, ``vertices``, ``seconds`` (wall time of the whole
        generation, written to disk), ``frames_per_second``, ``peak_rss_mb``
        (this process and its children while generating), the size written,
        the geometry throughput (compiled fused blend + pose, the same blend
        in NumPy, and a per-frame baseline without precomputed jaw fields,
        all measured in the same run) and the floors.
    """
    from lipcap.benchutil import PeakMemory, Timer
    from lipcap.meshseq import MeshSequence
    from sample_rigs.articulation import LipModel
    from sample_rigs.dynamics import trajectories
    from sample_rigs.face import build_face
    from sample_rigs.speech import _posed, generate, head_motion, sentence_phones

    tmp = None
    if out is None:
        tmp = Path(tempfile.mkdtemp(prefix="lipcap-bench-generator-"))
        out = tmp / "speech"
    try:
        # warm imports so the timing is the generator's, not the interpreter's
        import scipy.signal  # noqa: F401
        import scipy.spatial.transform  # noqa: F401

        with PeakMemory() as pm, Timer() as t:
            generate(out, minutes=minutes, seed=seed, n_vertices=n_vertices, progress=False, overwrite=True)
        seq = MeshSequence(out)
        size_mb = sum(p.stat().st_size for p in Path(out).rglob("*") if p.is_file()) / 2**20
        result = {
            "frames": seq.n_frames,
            "vertices": seq.n_vertices,
            "sentences": len(seq.sentences),
            "minutes_of_speech": seq.n_frames / seq.fps / 60.0,
            "seconds": t.seconds,
            "frames_per_second": seq.n_frames / t.seconds,
            "peak_rss_mb": pm.peak_mb,
            "written_mb": size_mb,
            "write_mb_per_second": size_mb / t.seconds,
        }
        # geometry: blended precomputed fields (as generate does) vs the per-frame baseline
        face = build_face(n_vertices=n_vertices)
        model = LipModel(face)
        rng = np.random.default_rng(0)
        phones = sentence_phones("the young boy pushed his bright blue wagon up the muddy hill", rng=rng)
        params = trajectories(phones, model, seq.fps, rng=rng)
        pose = head_motion(np.arange(len(params)), seq.fps, seed=0)
        _posed(model, params[:2], pose[:2])  # compile (or load the cached kernel) outside the timing
        with Timer() as tb:
            fast = _posed(model, params, pose)
        with Timer() as tn:
            mid = model.posed_numpy(params, pose)
        with Timer() as tp:
            slow = _per_frame_baseline(model, params, pose)
        result.update({
            "geometry_frames_per_second": len(params) / tb.seconds,
            "numpy_blend_geometry_frames_per_second": len(params) / tn.seconds,
            "baseline_per_frame_geometry_frames_per_second": len(params) / tp.seconds,
            "geometry_speedup_over_baseline": tp.seconds / tb.seconds,
            "numba_speedup_over_numpy_blend": tn.seconds / tb.seconds,
            "geometry_max_diff_from_baseline_mm": float(np.abs(fast.astype(np.float64) - slow).max()),
            "numpy_blend_max_diff_from_baseline_mm": float(np.abs(mid.astype(np.float64) - slow).max()),
        })
        result.update(_floors(seq))
        result["time_floor_seconds"] = TIME_FLOOR_SECONDS
        result["memory_floor_mb"] = MEMORY_FLOOR_MB
        result["meets_time_floor"] = bool(t.seconds <= TIME_FLOOR_SECONDS * minutes / 8.0)
        result["meets_memory_floor"] = bool(pm.peak_mb <= MEMORY_FLOOR_MB)
        return result
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
