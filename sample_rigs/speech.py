"""The synthetic talker: read sentences streamed to disk as a registered mesh sequence.

:func:`generate` reads corpus sentences (seeded order) with per-sentence
speaking rate, per-phone durations and per-instance target variation,
turns them into articulatory trajectories (:mod:`sample_rigs.dynamics`),
maps those to the face mesh (:mod:`sample_rigs.articulation`), adds a small
rigid head motion and writes everything, frame by frame, in the shared
mesh-sequence format (:mod:`lipcap.meshseq`) with exact ground truth.

Ground truth per frame (``extras/``):

``params`` [N, 6] float32
    the articulatory parameters (``meta.json`` ``param_names``), after the
    constraints and the contact clamp;
``aperture_mm`` [N] float32
    vertical gap between the inner upper and lower lip at the midline, face
    frame (>= 0; the lips touch at :data:`~sample_rigs.articulation.CONTACT_GAP_MM`);
``protrusion_mm`` [N] float32
    forward displacement from rest of the upper lip's most protruding
    midline point, face frame (relative to the rigid upper face);
``phase`` [N] int8
    0 opening-accelerating, 1 opening-decelerating, 2 closing-accelerating,
    3 closing-decelerating, -1 where the aperture's speed is below
    :data:`PHASE_SPEED_MIN_MM_S`;
``head_pose`` [N, 6] float32
    rotation vector (rad) and translation (mm) of the rigid head motion:
    stored vertices are ``R @ x_face + t``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from lipcap.atomic import load_json
from lipcap.durations import phone_durations
from lipcap.errors import LipcapError
from lipcap.lexicon import text_to_phones
from lipcap.meshseq import MeshSequenceWriter
from lipcap.phones import Phone
from sample_rigs.articulation import CONTACT_GAP_MM, PARAM_NAMES, LipModel
from sample_rigs.corpus import load_corpus, sentence_order
from sample_rigs.dynamics import trajectories
from sample_rigs.face import build_face

__all__ = [
    "generate", "phase_labels", "head_motion", "sentence_phones", "PHASE_SPEED_MIN_MM_S", "LIP_SPEED_BOUND_MM_S",
    "GENERATOR_VERSION",
]

GENERATOR_VERSION = 1
#: Below this aperture speed (mm/s) a frame has no phase (-1).
PHASE_SPEED_MIN_MM_S = 20.0
#: Physical bound on any vertex's frame-to-frame speed (mm/s) that the generator keeps.
LIP_SPEED_BOUND_MM_S = 500.0
#: Head motion amplitude: rotation (deg, each axis) and translation (mm, each axis), peak.
HEAD_ROTATION_DEG = 1.5
HEAD_TRANSLATION_MM = 2.5
#: The head turns about a point near the top of the neck (face frame, mm).
HEAD_PIVOT_MM = np.array([0.0, -60.0, -90.0])


def phase_labels(aperture, fps, *, speed_min=PHASE_SPEED_MIN_MM_S) -> np.ndarray:
    """Opening/closing and accelerating/decelerating phase of each frame.

    Parameters
    ----------
    aperture : ndarray [n]
        Aperture of one continuous take, mm.
    fps : float
    speed_min : float, keyword-only
        Frames whose aperture speed is below this (mm/s) get -1.

    Returns
    -------
    ndarray [n] int8
        0 opening-accelerating, 1 opening-decelerating, 2 closing-accelerating,
        3 closing-decelerating, -1 (still). Opening means the aperture grows;
        accelerating means its speed's magnitude grows (central differences).
    """
    a = np.asarray(aperture, float)
    if a.size < 3:
        return np.full(a.size, -1, np.int8)
    v = np.gradient(a) * fps
    acc = np.gradient(np.abs(v)) * fps
    ph = np.where(v > 0, np.where(acc > 0, 0, 1), np.where(acc > 0, 2, 3))
    ph[np.abs(v) < speed_min] = -1
    return ph.astype(np.int8)


def head_motion(frames, fps, *, seed=0) -> np.ndarray:
    """Small smooth rigid head motion at the given global frame numbers, [n, 6] (rotvec rad, mm).

    Notes
    -----
    Each of the six degrees of freedom is a sum of three sinusoids of
    seeded frequency (0.05 to 0.6 Hz) and phase, scaled so its peak is at
    most :data:`HEAD_ROTATION_DEG` / :data:`HEAD_TRANSLATION_MM`. The rotation
    turns about :data:`HEAD_PIVOT_MM`; the translation returned includes the
    pivot offset, so ``x = R @ x_face + t``.
    """
    rng = np.random.default_rng([int(seed), 4242])
    f = rng.uniform(0.05, 0.6, (6, 3))
    ph = rng.uniform(0.0, 2.0 * np.pi, (6, 3))
    w = rng.uniform(0.3, 1.0, (6, 3))
    w /= w.sum(1, keepdims=True)
    t = np.asarray(frames, float)[:, None, None] / fps
    s = (w * np.sin(2.0 * np.pi * f * t + ph)).sum(-1)       # [n, 6], |s| <= 1
    rot = s[:, :3] * np.deg2rad(HEAD_ROTATION_DEG)
    trans = s[:, 3:] * HEAD_TRANSLATION_MM
    R = Rotation.from_rotvec(rot).as_matrix()
    t_full = HEAD_PIVOT_MM - R @ HEAD_PIVOT_MM + trans
    return np.concatenate([rot, t_full], 1)


def sentence_phones(text: str, *, rng=None, rate: float = 1.0) -> list[Phone]:
    """Timed phones of one read sentence, ``h#`` at both edges (seconds from 0)."""
    labels = ["h#"] + text_to_phones(text) + ["h#"]
    return phone_durations(labels, rate=rate, rng=rng)


#: ``subset="heldout"`` reads every HELDOUT_EVERY-th corpus sentence (file order), ``"train"`` the rest.
HELDOUT_EVERY = 8
SUBSETS = ("all", "train", "heldout")


def corpus_subset(corpus, subset: str = "all"):
    """The corpus sentences of a fixed split: ``"all"``, ``"train"`` or ``"heldout"``.

    The split is by position in the corpus file (every ``HELDOUT_EVERY``-th
    sentence is held out), so a model trained on ``"train"`` has never heard
    the words of a ``"heldout"`` sentence in that order.
    """
    if subset not in SUBSETS:
        raise LipcapError(f"unknown sentence subset {subset!r} (choose from {', '.join(SUBSETS)})")
    if subset == "all":
        return tuple(corpus)
    held = subset == "heldout"
    return tuple(c for i, c in enumerate(corpus) if (i % HELDOUT_EVERY == HELDOUT_EVERY - 1) == held)


def _config(total_s, seed, n_vertices, fps, subset="all", subject=0):
    c = {"version": GENERATOR_VERSION, "seconds": float(total_s), "seed": int(seed), "n_vertices": int(n_vertices),
         "fps": float(fps)}
    if subset != "all":
        c["subset"] = subset
    if subject:  # recorded only for other talkers than the base face, so earlier recordings stay valid
        c["subject"] = int(subject)
    return c


def generate(out, *, minutes=None, seconds=None, seed=0, n_vertices=4261, progress=True, fps=60.0,
             overwrite=False, subset: str = "all", subject: int = 0) -> Path:
    """Stream a synthetic speech recording to disk as a mesh sequence.

    Parameters
    ----------
    out : path-like
        The mesh-sequence folder to write (replaced atomically when done).
    minutes, seconds : float, keyword-only
        Recording length (their sum); 8 minutes (the paper's) when neither is
        given. Sentences are whole, so the recording ends with the first
        sentence that reaches the length.
    seed : int, keyword-only
        Chooses the sentences' order and every random variation: the same
        seed gives the same bytes; the talker (face) is the same for all seeds.
    n_vertices : int, keyword-only
        Mesh density (the paper's 4,261 by default).
    progress : bool, keyword-only
        Show a progress bar.
    fps : float, keyword-only
    overwrite : bool, keyword-only
        Regenerate even if ``out`` already holds this exact recording, and
        write into a folder lipcap cannot prove it wrote (replacing only
        lipcap's own files there).
    subset : {"all", "train", "heldout"}, keyword-only
        Which corpus sentences are read (:func:`corpus_subset`): training
        and held-out recordings made with ``"train"`` and ``"heldout"``
        share no sentence, whatever their seeds.
    subject : int, keyword-only
        The talker's identity (:func:`sample_rigs.face.build_face`): 0 (the
        default) is the base face; others differ from it by a few mm in
        shape, vertex for vertex the same anatomical points.

    Returns
    -------
    pathlib.Path
        ``out``.

    Notes
    -----
    A finished folder whose ``meta.json`` records the same generator
    configuration is kept as it is (generation is deterministic), so an
    interrupted pipeline resumes without redoing it; an interrupted
    generation leaves no partial folder behind.
    """
    if minutes is None and seconds is None:
        minutes = 8.0
    total_s = float(minutes or 0.0) * 60.0 + float(seconds or 0.0)
    if not math.isfinite(total_s) or total_s <= 0:
        raise LipcapError(f"recording length must be positive, got {minutes!r} minutes + {seconds!r} seconds")
    if int(seed) != seed or seed < 0:
        raise LipcapError(f"seed must be a non-negative integer, got {seed!r}")
    if not math.isfinite(fps) or fps <= 0:
        raise LipcapError(f"fps must be positive, got {fps!r}")
    if isinstance(subject, bool) or int(subject) != subject or subject < 0:
        raise LipcapError(f"subject must be a non-negative integer, got {subject!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise LipcapError(f"{out}: exists and is not a folder; the mesh sequence needs a folder")
    config = _config(total_s, seed, n_vertices, fps, subset, subject)
    if not overwrite and (out / "meta.json").is_file():
        try:
            if load_json(out / "meta.json").get("generator") == config:
                return out
        except LipcapError:
            pass
    try:
        face = build_face(n_vertices=int(n_vertices), subject=int(subject))
    except ValueError as e:
        raise LipcapError(str(e)) from None
    model = LipModel(face)
    corpus = corpus_subset(load_corpus(), subset)
    target_frames = int(round(total_s * fps))
    # an upper bound on the sentences needed: the shortest sentence at the fastest rate
    order = sentence_order(max(1, int(target_frames / fps / 0.8) + 1), seed=seed, corpus=corpus)
    meta = {
        "generator": config,
        "source": "sample_rigs.speech synthetic talker",
        "param_names": list(PARAM_NAMES),
        "contact_gap_mm": CONTACT_GAP_MM,
        "phase_speed_min_mm_s": PHASE_SPEED_MIN_MM_S,
        "speed_bound_mm_s": LIP_SPEED_BOUND_MM_S,
        "head_pose": "rotation vector (rad) then translation (mm); vertices = R @ x_face + t",
        "landmarks_mm": {k: np.asarray(v).tolist() for k, v in face.landmarks.items()},
        "rest_vertices": "extras are per frame; the rest shape is frame-independent: see sample_rigs.face.build_face",
        "subject": int(subject),
    }
    groups = {k: np.asarray(v) for k, v in face.groups.items()}
    done = 0
    bar = tqdm(total=target_frames, unit="frame", desc="speech", disable=None if progress else True, leave=False)
    try:
        with MeshSequenceWriter(out, face.faces, groups, fps=fps, meta=meta, overwrite=overwrite) as w:
            for i, sent in enumerate(order):
                if done >= target_frames:
                    break
                rng = np.random.default_rng([int(seed), i, 1])
                rate = float(np.exp(rng.normal(0.0, 0.12)))
                phones = sentence_phones(sent.text, rng=rng, rate=rate)
                n = int(math.ceil(phones[-1].end * fps))
                params = trajectories(phones, model, fps, rng=rng, n_frames=n)
                aperture = model.aperture(params)
                protrusion = model.protrusion(params)
                pose = head_motion(done + np.arange(n), fps, seed=seed)
                w.begin_sentence(f"s{i:04d}_{sent.id}", text=sent.text, phones=phones)
                for a in range(0, n, 256):
                    b = min(n, a + 256)
                    X = _posed(model, params[a:b], pose[a:b])
                    w.append(X, params=params[a:b].astype(np.float32),
                             aperture_mm=aperture[a:b].astype(np.float32),
                             protrusion_mm=protrusion[a:b].astype(np.float32),
                             phase=phase_labels(aperture, fps)[a:b],
                             head_pose=pose[a:b].astype(np.float32))
                done += n
                bar.update(n)
    finally:
        bar.close()
    return out


def _posed(model, params, pose) -> np.ndarray:
    """Vertices [n, V, 3] float32 of parameters [n, 6] under head poses [n, 6]."""
    return model.posed(params, pose)
