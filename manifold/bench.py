"""``lipcap bench manifold``: the build at the paper's scale, against a dense baseline.

Steps timed (seconds) with their peak RSS (MiB, this process and its
children, sampled): data generation (not part of the build), every build
step, EM-PCA on the same frames, scikit-learn's ``PCA(100,
svd_solver="randomized")`` on the same stabilised F held in memory as
float32, and the landmark embedding with its error against the exact one.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from lipcap.benchutil import PeakMemory, Timer, emit, peak_rss_mb
from lipcap.errors import LipcapError
from lipcap.options import options_from_args
from manifold.options import ManifoldOptions

__all__ = ["run_bench"]


def _generate(data_dir: Path, minutes: float, vertices: int):
    try:
        from sample_rigs.speech import generate
    except ImportError:
        raise LipcapError(f"the synthetic talker (sample_rigs.speech) is not installed and the data folder {data_dir} "
                          f"holds no mesh sequence (meta.json); give a folder that holds one") from None
    seq = data_dir / f"speech_{minutes:g}min_{vertices}v"
    if not (seq / "meta.json").is_file():
        generate(seq, minutes=minutes, n_vertices=vertices, seed=0, progress=True)
    return seq


def _note(out, *keys):
    """Partial results on stderr as they come."""
    print("bench manifold: " + json.dumps({k: out.get(k) for k in keys}, default=str), file=sys.stderr, flush=True)


def run_bench(args) -> int:
    """Generate (or read ``args.data``) the talker's set, build the manifold and its baselines; print one JSON object."""
    from lipcap.meshseq import MeshSequence

    options = options_from_args(args, ManifoldOptions)
    out: dict = {}
    tmp = None
    if args.data:
        data_dir = Path(args.data)
        data_dir.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="lipcap-bench-manifold-")
        data_dir = Path(tmp.name)
    try:
        given = data_dir / "meta.json"
        with Timer() as t:
            seq_path = data_dir if given.is_file() else _generate(data_dir, args.minutes, args.vertices)
        out["generate_seconds"] = t.seconds
        seq = MeshSequence(seq_path)
        out["frames"] = seq.n_frames
        out["coordinates"] = 3 * seq.n_vertices
        out["sentences"] = len(seq.sentences)
        G, Yexact, comps, m99 = _bench_build(seq, options, out)
        _bench_landmarks(G, Yexact, args.landmarks, out)
        del G
        _bench_pca_baselines(seq, comps, m99, args, out)
        out["pca_seconds"] = out.get("pca_seconds")
        out["process_peak_rss_mb"] = peak_rss_mb()
        out["note"] = "timings on a shared 2-core machine; other jobs inflate them"
    finally:
        if tmp is not None:
            tmp.cleanup()
    emit(out, args.json)
    return 0


def _bench_build(seq, options, out):
    """The build, every step timed, one peak for the whole; its figures and the out-of-sample projection.

    Returns G, the exact Y (first 3 dimensions), the components and the
    number of components holding 99 % of the variance (for the baselines).
    """
    from .gmatrix import n_holding
    from .model import ManifoldModel
    from .report import truth_agreement

    model = ManifoldModel(options, progress=True)
    with PeakMemory() as pm, Timer() as t:
        model.fit(seq)
    out["seconds_total"] = t.seconds
    out["peak_rss_mb"] = pm.peak_mb
    for k, v in model.timings_.items():
        if k != "total":
            out[f"{k}_seconds"] = v
    out["options"] = options.to_dict()
    out["pca_iterations"] = model.pca_iterations_
    out["task_space_iterations"] = model._ts.n_iter_
    out["n_x"] = model.n_x_
    out["x_variance_first10"] = float(model.explained_variance_ratio_[:10].sum())
    out["x_recovered_first30"] = float(model.recovered_variance_ratio_[:30].sum())
    out["y_variance_first3"] = float(model.y_variance_ratio_[:3].sum())
    out["y_recovered_first3"] = float(model.y_recovered_ratio_[:3].sum())
    out["stabilise_residual_mm"] = float(model.stabilise_residual_mm_.mean())
    _note(out, *[k for k in out if k != "note"])
    agree = truth_agreement(model)  # the benchmark judges against the generator's truth
    if agree:
        out["phase_agreement_open_close"] = agree["open_close"]
        out["phase_agreement_four_way"] = agree["four_way"]
        out["phase_speed_threshold_mm_s"] = agree["speed_threshold_mm_s"]
        out["phase_accel_threshold_mm_s2"] = agree["accel_threshold_mm_s2"]
    m99 = n_holding(model.explained_variance_, 0.99)
    out["components_holding_99pct"] = m99

    # out-of-sample projection of a training sentence
    sl = seq.sentences[len(seq.sentences) // 2].slice
    with Timer() as t:
        Yo = model.transform_sequence(np.asarray(seq.vertices[sl]))
    ref = model.Y_[sl].astype(np.float64)
    out["oos_relative_error"] = float(np.linalg.norm(Yo - ref) / np.linalg.norm(ref))
    out["oos_seconds_per_frame"] = t.seconds / max(ref.shape[0], 1)
    G = model.g_matrix(model.Fx_.astype(np.float64), model.frame_sentence_)
    return G, model.Y_.astype(np.float64)[:, :3], model.components_, m99


def _bench_landmarks(G, Yexact, landmarks, out):
    """The landmark embedding and its error against the exact one."""
    from .distance import TaskSpace, procrustes_error

    with PeakMemory() as pm, Timer() as t:
        lm = TaskSpace(10, landmarks=landmarks).fit(G)
    out["landmarks"] = landmarks
    out["landmark_seconds"] = t.seconds
    out["landmark_peak_rss_mb"] = pm.peak_mb
    out["landmark_procrustes_error_first3"] = procrustes_error(lm.Y_[:, :3], Yexact)
    _note(out, "landmark_seconds", "landmark_procrustes_error_first3", "oos_relative_error")


def _bench_pca_baselines(seq, comps, m99, args, out):
    """EM-PCA, the default PCA rerun and scikit-learn's randomized PCA on the same stabilised frames."""
    from .empca import em_pca, principal_angles, subspace_pca
    from .stabilise import StabilisedFrames

    src = StabilisedFrames([seq]).fit(chunk_size=1024)

    def blocks():
        return src.chunks(1024, centred=True)

    blocks.n_samples, blocks.n_features = src.n_frames, src.n_features
    if not args.skip_em:
        with PeakMemory() as pm, Timer() as t:
            em = em_pca(blocks, 100, progress=True)
        out["em_pca_seconds"] = t.seconds
        out["em_pca_iterations"] = em.n_iter
        out["em_pca_peak_rss_mb"] = pm.peak_mb
        out["em_vs_default_max_angle_rad"] = float(principal_angles(em.components[:m99], comps[:m99]).max())
        _note(out, "em_pca_seconds", "em_pca_iterations", "em_vs_default_max_angle_rad")
        del em

    # the default PCA again, on the same stabilised frames, right before
    # scikit-learn's (the load of a shared machine drifts over a long run)
    with PeakMemory() as pm, Timer() as t:
        sub = subspace_pca(blocks, 100, progress=True)
    out["pca_rerun_seconds"] = t.seconds
    out["pca_rerun_iterations"] = sub.n_iter
    out["pca_rerun_peak_rss_mb"] = pm.peak_mb
    del sub
    _note(out, "pca_rerun_seconds", "pca_rerun_iterations")

    if not args.skip_sklearn:  # scikit-learn's randomized PCA on the same F, in memory
        from sklearn.decomposition import PCA

        F = np.empty((src.n_frames, src.n_features), np.float32)
        for a, b in src.chunks(2048, centred=False):
            F[a : a + b.shape[0]] = b
        with PeakMemory() as pm, Timer() as t:
            sk = PCA(100, svd_solver="randomized", random_state=0).fit(F)
        out["sklearn_pca_seconds"] = t.seconds
        out["sklearn_pca_peak_rss_mb"] = pm.peak_mb
        out["max_principal_angle_rad"] = float(principal_angles(comps[:m99], sk.components_[:m99]).max())
