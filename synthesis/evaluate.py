"""Evaluation of synthesis on held-out sentences, every method side by side.

Metrics (per sentence, then the mean over sentences weighted by frames):

``lve_mm``
    Lip vertex error: per frame the largest Euclidean (plain, not squared)
    distance between synthesised and recorded vertices of the ``lips``
    group, averaged over frames.
``mean_vertex_error_mm``
    Euclidean distance averaged over all vertices and frames.
``velocity_error_mm_per_frame``
    Euclidean distance between synthesised and recorded per-frame
    displacements (``v_t - v_{t-1}``) of the ``lips`` vertices, averaged.
``y_trajectory_error``
    Euclidean distance in the first three dimensions of Y between the
    synthesised and the recorded trajectory, averaged over frames (units of
    Y); for the X interpolations the synthesised meshes are projected into Y
    by the model.

The recorded frames are first stabilised into the model's face frame.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from lipcap.errors import LipcapError
from synthesis.synth import METHODS, Synthesiser
from synthesis.targets import midpoint_targets

__all__ = ["sentence_metrics", "evaluate_heldout", "evaluate_model", "summarise", "check_topology", "phone_label_method"]


def sentence_metrics(pred, truth, lips, *, y_pred=None, y_true=None) -> dict:
    """Errors of one synthesised sentence against the recording.

    Parameters
    ----------
    pred, truth : array [n, V, 3]
        Synthesised and recorded meshes (mm, same frame).
    lips : int array
        Indices of the lip vertices.
    y_pred, y_true : array [n, dY], optional

    Returns
    -------
    dict with ``lve_mm``, ``mean_vertex_error_mm``,
    ``velocity_error_mm_per_frame``, ``y_trajectory_error``, ``frames``.
    """
    pred = np.asarray(pred, np.float64)
    truth = np.asarray(truth, np.float64)
    if pred.shape != truth.shape:
        raise ValueError(f"prediction {pred.shape} and truth {truth.shape} differ")
    d = np.linalg.norm(pred - truth, axis=2)
    out = {
        "lve_mm": float(d[:, lips].max(axis=1).mean()),
        "mean_vertex_error_mm": float(d.mean()),
        "velocity_error_mm_per_frame": float(
            np.linalg.norm(np.diff(pred[:, lips], axis=0) - np.diff(truth[:, lips], axis=0), axis=2).mean()
        ) if pred.shape[0] > 1 else 0.0,
        "y_trajectory_error": float("nan"),
        "frames": int(pred.shape[0]),
    }
    if y_pred is not None and y_true is not None:
        yp = np.asarray(y_pred, np.float64)[:, :3]
        yt = np.asarray(y_true, np.float64)[:, :3]
        if np.isfinite(yp).all():
            out["y_trajectory_error"] = float(np.linalg.norm(yp - yt, axis=1).mean())
    return out


def summarise(rows) -> dict:
    """Frame-weighted means of per-sentence metrics."""
    if not rows:
        return {}
    w = np.array([r["frames"] for r in rows], np.float64)
    out = {}
    for k in ("lve_mm", "mean_vertex_error_mm", "velocity_error_mm_per_frame", "y_trajectory_error"):
        v = np.array([r[k] for r in rows], np.float64)
        ok = np.isfinite(v)
        out[k] = float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() else None
    out["frames"] = int(w.sum())
    return out


def check_topology(space, seq) -> None:
    """One-line error when a sequence's mesh differs from the model's."""
    if seq.n_vertices != space.n_vertices or seq.faces.shape != np.asarray(space.faces).shape or not np.array_equal(seq.faces, space.faces):
        raise LipcapError(
            f"{seq.path}: mesh topology ({seq.n_vertices} vertices, {seq.faces.shape[0]} faces) differs from the model's "
            f"({space.n_vertices} vertices, {np.asarray(space.faces).shape[0]} faces): a model of a different mesh"
        )


def evaluate_heldout(synth: Synthesiser, seq, *, methods=METHODS, max_sentences=None, progress=True,
                     keep_trajectories=False, extra_methods=(), sentence_ids=None):
    """Synthesise every held-out sentence from its phone mid-point targets with every method.

    Parameters
    ----------
    synth : Synthesiser (fitted)
    seq : MeshSequence
        Held-out sentences with phone labels (not in the model).
    methods : sequence of str
    max_sentences : int, optional
    keep_trajectories : bool
        Also return the recorded and synthesised Y of every sentence (plots).
    extra_methods : sequence of (name, callable)
        ``callable(phones, n_frames) -> SynthResult`` run on the same sentences
        (e.g. synthesis from the phone labels alone).
    sentence_ids : sequence of str, optional
        Only these of the sentences (after ``max_sentences``), in the sequence's order.

    Returns
    -------
    report : dict
        ``{method: {"lve_mm", ..., "sentences": {id: {...}}}}``.
    trajectories : list of dict (only with ``keep_trajectories``)
    """
    space = synth.space_
    check_topology(space, seq)
    if space.transform is None:
        raise LipcapError(f"{space.source or 'model'}: cannot project held-out frames into Y (no transform_sequence)")
    lips = seq.group("lips")
    sents = [s for s in seq.sentences if s.frames >= 2 and seq.phones(s.id)]
    if not sents:
        raise LipcapError(f"{seq.path}: no sentence with phone labels to evaluate")
    if max_sentences:
        sents = sents[: int(max_sentences)]
    if sentence_ids is not None:
        wanted = set(sentence_ids)
        sents = [s for s in sents if s.id in wanted]
    slices = [slice(s.start, s.stop) for s in sents]
    names = list(methods) + [n for n, _ in extra_methods]
    rows = {m: {} for m in names}
    trajectories = []
    for s in tqdm(sents, desc="evaluate", disable=None if progress else True, unit="sentence", leave=False):
        raw = np.asarray(seq.vertices[s.slice], np.float32)
        truth = np.asarray(space.stabilise(raw), np.float32) if space.stabilise is not None else raw
        y_true = np.asarray(space.transform(raw, [slice(0, s.frames)]), np.float64)
        phones = seq.phones(s.id)
        tg = midpoint_targets(space, y_true, phones, fps=seq.fps)
        traj = {"id": s.id, "y_true": y_true, "targets": tg, "y": {}}
        results = [(m, synth.synthesise(tg, m)) for m in methods]
        results += [(n, fn(phones, s.frames)) for n, fn in extra_methods]
        for m, r in results:
            rows[m][s.id] = sentence_metrics(r.vertices, truth, lips, y_pred=r.y, y_true=y_true)
            if r.fallbacks:
                rows[m][s.id]["fallbacks"] = len(r.fallbacks)
            traj["y"][m] = r.y
        if keep_trajectories:
            trajectories.append(traj)
    report = {}
    for m in names:
        report[m] = {**summarise(list(rows[m].values())), "sentences": rows[m]}
    return (report, trajectories) if keep_trajectories else report


def phone_label_method(synth: Synthesiser, *, method: str = "default"):
    """An evaluation method synthesising from the phone labels alone (no recorded targets)."""
    tm = synth.phone_targets()  # with the synthesiser's options.targets

    def run(phones, n_frames):
        return synth.synthesise(tm.targets(phones, n_frames, fps=synth.space_.fps), method)

    return run


def evaluate_model(model, heldout, options=None, *, methods=None, max_sentences=None, phones_method: bool = True,
                   keep_trajectories: bool = False, executor=None, jobs=None, progress: bool = True):
    """:func:`evaluate_heldout` of a model folder, one held-out sentence per task on an executor.

    Parameters
    ----------
    model, heldout : path-like
        A manifold model folder and a held-out mesh sequence with phone labels.
    options : synthesis.options.SynthOptions, optional
    methods : sequence of str, optional
        Default: every method (:data:`synthesis.synth.METHODS` and ``EXTRA_METHODS``).
    phones_method : bool
        Also the synthesis from the phone labels alone (``phones``), where
        the model has training phones.
    executor, jobs
        As :func:`lipcap.parallel.run_tasks` (default: the command's
        ``--executor``, else a local pool of all CPUs). Each worker loads the
        model and fits the synthesiser once.

    Returns
    -------
    report : dict
        As :func:`evaluate_heldout`, the same figures whatever the executor
        (the sentences are summarised in the sequence's order).
    trajectories : list of dict (only with ``keep_trajectories``)
    """
    from pathlib import Path

    from lipcap.meshseq import MeshSequence
    from lipcap.parallel import raise_first_failure, run_tasks
    from synthesis.options import SynthOptions
    from synthesis.space import load_space
    from synthesis.synth import EXTRA_METHODS

    options = SynthOptions() if options is None else options
    methods = list(METHODS + EXTRA_METHODS) if methods is None else list(methods)
    model, heldout = str(Path(model).resolve()), str(Path(heldout).resolve())
    seq = MeshSequence(heldout)
    sents = [s for s in seq.sentences if s.frames >= 2 and seq.phones(s.id)]
    if not sents:
        raise LipcapError(f"{heldout}: no sentence with phone labels to evaluate")
    if max_sentences:
        sents = sents[: int(max_sentences)]
    base = {"model": model, "heldout": heldout, "options": options.to_dict(), "methods": methods,
            "phones_method": bool(phones_method)}
    # the model checked against the sequence here, so that a bad pair fails before any task; the fit
    # is left to the tasks (once per worker; inline, once in this process)
    space = load_space(model)
    check_topology(space, seq)
    if space.transform is None:
        raise LipcapError(f"{space.source or 'model'}: cannot project held-out frames into Y (no transform_sequence)")
    results = run_tasks(evaluate_sentence, [dict(base, sentence=s.id) for s in sents], executor=executor, jobs=jobs,
                        desc="evaluate", progress=progress)
    raise_first_failure(results, lambda t, n: f"{heldout}: sentence {t['sentence']} failed to evaluate")
    rows, trajectories = {}, []
    for _, (part, traj), _ in results:
        for m, rec in part.items():
            rows.setdefault(m, {}).update(rec["sentences"])
        trajectories.extend(traj)
    report = {m: {**summarise(list(r.values())), "sentences": r} for m, r in rows.items()}
    return (report, trajectories) if keep_trajectories else report


#: a process's fitted synthesisers, by model folder and options: a worker fits each once
_SYNTH: dict = {}


def _key(options: dict) -> str:
    import json

    return json.dumps(options, sort_keys=True)


def _synthesiser(model: str, options: dict) -> Synthesiser:
    from pathlib import Path

    from lipcap.resume import content_key
    from synthesis.options import SynthOptions
    from synthesis.space import load_space

    # the model's own content in the key: a model rebuilt at the same path is fitted again
    key = (model, content_key(Path(model) / "model.json"), _key(options))
    if key not in _SYNTH:
        _SYNTH.clear()  # one model at a time: a worker's memory holds one
        _SYNTH[key] = Synthesiser(SynthOptions.from_dict(options)).fit(load_space(model))
    return _SYNTH[key]


def evaluate_sentence(task: dict):
    """One held-out sentence of :func:`evaluate_model` (a pure task: paths and options).

    Returns
    -------
    (dict, list)
        :func:`evaluate_heldout`'s report and trajectories for that sentence.
    """
    from lipcap.meshseq import MeshSequence

    synth = _synthesiser(task["model"], task["options"])
    extra = [("phones", phone_label_method(synth))] if task["phones_method"] and synth.space_.training_phones else []
    return evaluate_heldout(synth, MeshSequence(task["heldout"]), methods=task["methods"], progress=False,
                            keep_trajectories=True, extra_methods=extra, sentence_ids=[task["sentence"]])
