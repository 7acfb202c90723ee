"""``lipcap bench synth``: synthesis speed and the held-out evaluation, one JSON object.

Speed: 3-second utterances (the phones of held-out sentences up to 3 s) are
synthesised from their phone labels with the default method on a model of
the generated 8-minute set: target choice, the fixed-length Viterbi through
the targets, the recorded windows and the meshes from ``F^x`` (the default
method has no inverse map; ``realtime_factor_paper`` times the paper's
method, whose 3-D inverse map reads the training frames). Training and
held-out speech are spoken from disjoint halves of the corpus. ``realtime_factor`` is frames produced per second of wall time
divided by 60. Baselines in the same run: the same paths with a dense
``K x K`` Viterbi on a sample of segments (what the sparse passes buy), the
whole-graph sparse pass and the compiled corridor pass on the same sample,
the NumPy forward pass instead of the compiled one (what numba buys), the
paper's 3-D inverse map and linear interpolation in X.

Evaluation: every method on the held-out sentences with phone mid-point
targets (see :mod:`synthesis.evaluate`).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from lipcap.atomic import load_json, save_json
from lipcap.benchutil import PeakMemory, Timer, emit
from lipcap.errors import LipcapError
from lipcap.options import options_from_args
from lipcap.phones import Phone
from synthesis.options import SynthOptions

__all__ = ["run_bench", "dense_viterbi"]


def dense_viterbi(logA, a, b, n):
    """Textbook dense Viterbi from state ``a`` to ``b`` in ``n`` steps (the speed baseline)."""
    K = logA.shape[0]
    delta = np.full(K, -np.inf)
    delta[a] = 0.0
    psi = np.zeros((n, K), np.int64)
    for t in range(n):
        s = delta[:, None] + logA
        psi[t] = np.argmax(s, axis=0)
        delta = s[psi[t], np.arange(K)]
    path = [b]
    for t in range(n - 1, -1, -1):
        path.append(psi[t][path[-1]])
    return np.array(path[::-1]), float(delta[b])


def _crop(phones, seconds=3.0):
    out = [p for p in phones if p.end <= seconds + 1e-9]
    if not out:
        return None
    if out[-1].end < seconds:
        out.append(Phone(out[-1].end, seconds, "h#"))
    return out


def _model_version():
    from manifold import model as mm

    # the model format: a model of an earlier format is rebuilt, not reused
    return mm.VERSION


def _prepare(args, work: Path):
    try:
        from sample_rigs.speech import generate
    except ImportError as e:
        raise LipcapError(f"the benchmark needs the synthetic talker (sample_rigs.speech): {e}") from None
    from manifold import ManifoldModel, ManifoldOptions

    timings = {}
    model_path = Path(args.model) if args.model else work / "model"
    if args.heldout:
        held = Path(args.heldout)
    else:
        held = work / "heldout"
        with Timer() as t:  # returns at once when the folder holds this very recording
            generate(held, seconds=args.heldout_seconds, seed=1, subset="heldout", progress=False)
        timings["generate_heldout_seconds"] = t.seconds
    if not args.model:
        train = work / "train"
        with Timer() as t:
            generate(train, minutes=args.minutes, seed=0, subset="train", progress=False)
        timings["generate_train_seconds"] = t.seconds
        # the model is rebuilt when the training recording or the model's settings changed
        made_from = {"generator": load_json(train / "meta.json").get("generator"),
                     "model": ManifoldOptions().to_dict(), "version": _model_version()}
        stamp = work / "model_source.json"
        fresh = (model_path / "model.json").is_file() and stamp.is_file() and load_json(stamp) == made_from
    if not args.model and not fresh:
        with Timer() as t:
            ManifoldModel(progress=True).fit(train).save(model_path)
        timings["manifold_fit_seconds"] = t.seconds
        save_json(stamp, made_from)
    return model_path, held, timings


def run_bench(args) -> int:
    from lipcap.meshseq import MeshSequence
    from synthesis.evaluate import evaluate_heldout, phone_label_method
    from synthesis.space import load_space
    from synthesis.synth import METHODS, Synthesiser
    from synthesis.viterbi import fixed_length_path, segment_path_numba

    options = options_from_args(args, SynthOptions)
    if args.work:
        work = Path(args.work)
        work.mkdir(parents=True, exist_ok=True)
        tmp = None
    else:
        tmp = tempfile.TemporaryDirectory(prefix="lipcap-bench-synth-")
        work = Path(tmp.name)
    try:
        model_path, held_path, result = _prepare(args, work)
        with PeakMemory() as mem:
            with Timer() as t:
                space = load_space(model_path)
            result["model_load_seconds"] = t.seconds
            held = MeshSequence(held_path)
            with Timer() as t:
                synth = Synthesiser(options).fit(space)
                tm = synth.phone_targets()
                synth.inverse_map("simplex")
                synth.inverse_map("delaunay3")
            result["synthesiser_fit_seconds"] = t.seconds
            utterances = [u for u in (_crop(held.phones(s.id)) for s in held.sentences) if u]
            if not utterances:
                raise LipcapError(f"{held_path}: no sentence with phone labels")
            result.update({
                "training_frames": space.n_frames, "training_minutes": space.n_frames / space.fps / 60.0,
                "n_states": int(synth.markov_.n_states_), "n_edges": synth.markov_.n_edges_,
                "n_vertices": space.n_vertices, "utterances": len(utterances), "utterance_seconds": 3.0,
            })
            targets = [tm.targets(u, 180) for u in utterances]
            # warm up (numba compile, page cache) outside the timings
            synth.synthesise(targets[0], "default")
            nb = Synthesiser(options.with_values({"viterbi.backend": "numpy"})).fit(space)
            nb._maps = synth._maps
            nb.synthesise(targets[0], "default")

            def timed(fn, reps):
                best = np.inf
                for _ in range(reps):
                    t0 = time.perf_counter()
                    for u, tg in zip(utterances, targets):
                        fn(u, tg)
                    best = min(best, time.perf_counter() - t0)
                return best

            frames = 180 * len(utterances)
            reps = max(1, args.repeats)
            from threadpoolctl import threadpool_limits

            blas = threadpool_limits(limits=1)  # small matrix products: one BLAS thread avoids thrashing
            s_default = timed(lambda u, tg: synth.synthesise(tm.targets(u, 180), "default"), reps)
            s_numba = timed(lambda u, tg: nb.synthesise(tm.targets(u, 180), "default"), reps)
            s_paper = timed(lambda u, tg: synth.synthesise(tg, "paper"), reps)
            s_linx = timed(lambda u, tg: synth.synthesise(tg, "linear_x"), reps)
            s_path = timed(lambda u, tg: synth.state_path(tg), reps)
            blas.restore_original_limits()
            result["realtime_factor"] = frames / s_default / 60.0
            result["realtime_factor_numpy_viterbi_baseline"] = frames / s_numba / 60.0
            result["realtime_factor_paper"] = frames / s_paper / 60.0
            result["realtime_factor_linear_x_baseline"] = frames / s_linx / 60.0
            result["synthesis_seconds_per_3s_utterance"] = s_default / len(utterances)
            result["state_path_seconds_per_3s_utterance"] = s_path / len(utterances)
            # dense K x K Viterbi baseline on the same segments (a sample: it is slow)
            Lc = synth.markov_.log_transmat_.tocoo()
            logA = np.full((synth.markov_.n_states_,) * 2, -np.inf)
            logA[Lc.row, Lc.col] = Lc.data
            segs = [(int(tg.states[i]), int(tg.states[i + 1]), int(tg.frames[i + 1] - tg.frames[i]))
                    for tg in targets for i in range(tg.frames.size - 1)][: args.dense_segments]
            with Timer() as t:
                dense = [dense_viterbi(logA, a, b, n)[1] for a, b, n in segs]
            with Timer() as t2:
                sparse = [fixed_length_path(synth.markov_, a, b, n).log_probability for a, b, n in segs]
            with Timer() as t3:
                corridor = [segment_path_numba(synth.markov_, a, b, n) for a, b, n in segs]
            result["viterbi_segments_timed"] = len(segs)
            result["viterbi_dense_baseline_seconds"] = t.seconds
            result["viterbi_sparse_seconds"] = t2.seconds
            result["viterbi_corridor_seconds"] = t3.seconds
            ok = [np.isfinite(d) for d in dense]
            result["viterbi_sparse_equals_dense"] = bool(np.allclose(np.array(dense)[ok], np.array(sparse)[ok], atol=1e-8))
            result["viterbi_corridor_equals_dense"] = bool(all(
                (c is None) == (not o) and (c is None or abs(c[1] - d) < 1e-8) for c, d, o in zip(corridor, dense, ok)))
            # held-out evaluation, every method side by side
            with Timer() as t:
                report = evaluate_heldout(synth, held, methods=METHODS + ("linear_x_context",),
                                          extra_methods=[("phones", phone_label_method(synth))])
            result["evaluation_seconds"] = t.seconds
            # the paper's method exactly as published (no smoothing of the discretisation)
            raw = Synthesiser(options.replace(smooth_sigma=0.0)).fit(space)
            raw._maps = synth._maps
            published = evaluate_heldout(raw, held, methods=("paper",), progress=False)["paper"]
        result["peak_memory_mb"] = mem.peak_mb
        result["options"] = options.to_dict()
        for m, r in report.items():
            for k in ("lve_mm", "mean_vertex_error_mm", "velocity_error_mm_per_frame", "y_trajectory_error"):
                result[f"{m}_{k}"] = r[k]
        for k in ("lve_mm", "mean_vertex_error_mm", "velocity_error_mm_per_frame", "y_trajectory_error"):
            result[f"paper_as_published_{k}"] = published[k]
        result["heldout_sentences"] = len(report["default"]["sentences"])
        result["heldout_frames"] = report["default"]["frames"]
        result["default_beats_linear_x_lve"] = report["default"]["lve_mm"] < report["linear_x"]["lve_mm"]
        result["paper_beats_linear_y_y_error"] = report["paper"]["y_trajectory_error"] < report["linear_y"]["y_trajectory_error"]
        result["paper_as_published_beats_linear_y_y_error"] = published["y_trajectory_error"] < report["linear_y"]["y_trajectory_error"]
        result["realtime_floor_100x_met"] = result["realtime_factor"] >= 100.0
    finally:
        if tmp is not None:
            tmp.cleanup()
    emit(result, args.json)
    return 0
