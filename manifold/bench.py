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


# -- --scale S: the build of S times the paper's corpus, as `lipcap manifold build` runs it ----------------
#: frames of the subsample whose exact embedding judges the scaled build
SUBSAMPLE_FRAMES = 20000


def _set_flags(options) -> list[str]:
    """``--set KEY=VALUE`` of every option that differs from its default."""
    from lipcap.options import describe

    flags = []
    for d in describe(options):
        if d["value"] != d["default"]:
            v = d["value"]
            flags += ["--set", f"{d['name']}={'none' if v is None else v}"]
    return flags


def _run_build(seq_path, model_path, options) -> tuple[float, float, dict]:
    """``lipcap manifold build`` in a child process: wall seconds, its peak RSS (MiB, the kernel's) and its JSON."""
    import os
    import subprocess
    import time

    cmd = [sys.executable, "-m", "lipcap.cli", "manifold", "build", str(seq_path), "-o", str(model_path), "--json",
           "-q", *_set_flags(options)]  # no --overwrite: a folder there that lipcap did not write is refused
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, text=True)
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own resource use, its peak RSS among it
        seconds = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        out, err = fo.read(), fe.read()
    if proc.returncode != 0:
        last = err.strip().splitlines()[-1] if err.strip() else ""
        raise LipcapError(f"lipcap manifold build failed (exit status {proc.returncode}): {last}")
    return seconds, usage.ru_maxrss / 1024.0, json.loads(out.strip().splitlines()[-1])


def _exact_subsample(model, n_sub, seed=0):
    """The exact embedding of ``n_sub`` random training frames and their Y in the model (first 3 dimensions).

    The subsample's G rows are the model's own (its X, its scaling, velocities
    within the training sentences); its task space is the exact route (the
    n_sub x n_sub distance matrix in RAM). For the PCA of D rows the scores
    of a subsample scale as sqrt(n_sub / n) (column sampling, as the landmark
    route's sqrt(n / M)); the exact ones are rescaled by sqrt(n / n_sub)
    before the orthogonal alignment. Classical MDS needs no rescaling.
    """
    from .distance import TaskSpace

    n = model.n_frames_
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(n, min(n_sub, n), replace=False))
    G = model.g_matrix(model.Fx_.astype(np.float64), model.frame_sentence_)[idx]
    ts = TaskSpace(model.n_y, method=model._ts.method, random_state=seed).fit(G)
    scale = np.sqrt(n / idx.size) if model._ts.method == "pca" else 1.0
    return model.Y_[idx, :3].astype(np.float64), ts.Y_[:, :3].astype(np.float64) * scale, idx.size


def _pool_comparison(model, seq, out):
    """One landmark task space and one PCA pass, in this process and as block tasks on a local pool of 2."""
    from lipcap.parallel import make_executor

    from .distance import TaskSpace
    from .model import _TaskBlocks
    from .stabilise import StabilisedFrames
    from .empca import _pass_products

    o = model.options
    G = model.g_matrix(model.Fx_.astype(np.float64), model.frame_sentence_)
    M = model._ts.landmark_index_.size if model._ts.landmark_index_ is not None else o.task_space.auto_landmarks
    src = StabilisedFrames([seq])
    src.R_, src.t_, src.mean_ = model.rigid_R_, model.rigid_t_, model.mean_
    C32 = np.ascontiguousarray(np.random.default_rng(0).standard_normal((src.n_features, o.pca.n_components +
                                                                          o.pca.oversamples)), np.float32)

    def blocks():
        return src.chunks(o.chunk_size, centred=True)

    for label, ex in (("in_process", None), ("local_pool_2", "pool")):
        pool = make_executor(2) if ex else None  # lipcap's local pool of 2 workers
        try:
            with PeakMemory() as pm, Timer() as t:
                TaskSpace(o.task_space.dims, method=o.task_space.method, landmarks=M, block_rows=o.block_rows,
                          scratch_dir=o.scratch_dir, executor=pool, random_state=o.random_state).fit(G)
            out[f"task_space_seconds_{label}"] = t.seconds
            out[f"task_space_peak_rss_mb_{label}"] = pm.peak_mb
            with tempfile.TemporaryDirectory(prefix="lipcap-pca-", dir=o.scratch_dir) as tmp, Timer() as t:
                if pool is None:
                    blocks.n_samples, blocks.n_features = src.n_frames, src.n_features
                    _pass_products(blocks, C32, False, "pca pass", src.n_frames)
                else:
                    _TaskBlocks(src, tmp, o.block_rows, pool, False).pass_products(C32, True)
            out[f"pca_pass_seconds_{label}"] = t.seconds
        finally:
            if pool is not None:
                pool.shutdown()
        _note(out, f"task_space_seconds_{label}", f"pca_pass_seconds_{label}")


def run_scale_bench(args) -> int:
    """``lipcap bench manifold --scale S``: build S x the paper's 8 minutes with ``lipcap manifold build``.

    Prints one JSON object: ``seconds_total`` and ``peak_rss_mb`` of the
    build (a child process; its peak from the kernel), ``landmarks`` (of the
    route taken, none for exact), ``procrustes_error_first3_vs_exact`` (the
    model's first three Y dimensions on a 20,000-frame subsample against the
    exact embedding of that subsample: relative Frobenius error after the
    best orthogonal alignment, :func:`manifold.distance.procrustes_error`)
    and SciPy's ``procrustes`` disparity of the same, and, unless
    ``--skip-pool``, one landmark task space and one PCA pass timed in this
    process and as block tasks on a local pool of 2 workers.
    """
    import os

    from scipy.spatial import procrustes

    from lipcap.meshseq import MeshSequence

    from .distance import procrustes_error
    from .model import ManifoldModel

    options = options_from_args(args, ManifoldOptions)
    minutes = 8.0 * args.scale
    out: dict = {"scale": args.scale, "minutes": minutes}
    tmp = None
    if args.data:
        data_dir = Path(args.data)
        data_dir.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="lipcap-bench-manifold-")
        data_dir = Path(tmp.name)
    try:
        with Timer() as t:
            seq_path = data_dir if (data_dir / "meta.json").is_file() else _generate(data_dir, minutes, args.vertices)
        out["generate_seconds"] = t.seconds  # not part of the build
        seq = MeshSequence(seq_path)
        out["frames"], out["coordinates"], out["sentences"] = seq.n_frames, 3 * seq.n_vertices, len(seq.sentences)
        out["load_average_before"] = os.getloadavg()[0]
        model_path = data_dir.parent / f"{data_dir.name}-model" if args.data else data_dir / "model"
        seconds, peak, summary = _run_build(seq_path, model_path, options)
        out["seconds_total"] = seconds
        out["peak_rss_mb"] = peak
        out["load_average_after"] = os.getloadavg()[0]
        out["build_timings_seconds"] = summary["timings_seconds"]
        _note(out, "frames", "seconds_total", "peak_rss_mb", "load_average_after")
        model = ManifoldModel.load(model_path)  # every array with allow_pickle=False, checked by manifold.schema
        meta = json.loads((model_path / "model.json").read_text())
        out["task_space_route"] = meta["task_space"].get("route", "exact")
        out["landmarks"] = meta["task_space"].get("landmarks")
        out["kmeans"] = meta.get("kmeans", "full")
        out["y_variance_first3"] = float(model.y_variance_ratio_[:3].sum())
        with Timer() as t:
            Ym, Ye, n_sub = _exact_subsample(model, args.subsample)
        out["subsample_frames"] = n_sub
        out["exact_subsample_seconds"] = t.seconds
        out["procrustes_error_first3_vs_exact"] = procrustes_error(Ym, Ye)
        out["procrustes_disparity_first3_vs_exact"] = float(procrustes(Ye, Ym)[2])
        _note(out, "procrustes_error_first3_vs_exact", "procrustes_disparity_first3_vs_exact")
        agree = None
        try:
            from .report import truth_agreement

            agree = truth_agreement(model)
        except LipcapError:
            pass
        if agree:
            out["phase_agreement_open_close"] = agree["open_close"]
            out["phase_agreement_four_way"] = agree["four_way"]
        if not args.skip_pool:
            _pool_comparison(model, seq, out)
        out["options"] = options.to_dict()
        out["note"] = "timings on a shared 2-core machine; other jobs inflate them (load averages above)"
    finally:
        if tmp is not None:
            tmp.cleanup()
    emit(out, args.json)
    return 0
