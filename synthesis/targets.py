"""Choosing timed targets on the manifold.

(a) :func:`midpoint_targets`: from a recorded utterance, the states of its
frames at the phone mid-points (the paper's Fig. 3 experiment).

(b) :class:`PhoneTargetModel`: from phone labels alone. The paper leaves this
open ("how the targets are chosen according to the phonetic structure of an
utterance") and notes that coarticulation moves the targets: the bilabial
clusters spread "across all velocities - likely a result of the surrounding
phonetic context". Each phone's target is therefore chosen from the
training instances of the same phone *in the same context*, backing off
from the full triphone to classes of neighbours to the phone alone.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from lipcap.errors import LipcapError
from lipcap.phones import BILABIALS, LABIODENTALS, ROUNDED, SILENCES, UNKNOWN, VOWELS, check_phones, fold39
from synthesis.synth import Targets
from synthesis.viterbi import reachable_within

__all__ = ["midpoint_frames", "midpoint_targets", "PhoneTargetModel", "context_class"]

_OPEN = ("aa", "ae", "ah", "aw", "ay", "eh", "ao", "ax")


def midpoint_frames(phones, n_frames: int, fps: float = 60.0, *, skip_silence: bool = False):
    """Frames of the phone mid-points and the index of the phone of each.

    Mid-points are rounded to the nearest frame and clipped to the utterance;
    when two phones fall on one frame the first is kept. Unknown segments
    (:data:`lipcap.phones.UNKNOWN`, MFA's ``spn``) have none: the motion
    across them is the path between their neighbours' targets.

    Returns
    -------
    frames : ndarray [m] int64, strictly increasing
    which : ndarray [m] int64, index into ``phones``
    """
    frames, which = [], []
    for i, p in enumerate(phones):
        if p.label == UNKNOWN or (skip_silence and p.label in SILENCES):
            continue
        f = int(np.clip(round(p.mid * fps), 0, n_frames - 1))
        if frames and f <= frames[-1]:
            continue
        frames.append(f)
        which.append(i)
    return np.asarray(frames, np.int64), np.asarray(which, np.int64)


def midpoint_targets(space, Y, phones, *, fps: float | None = None) -> Targets:
    """Targets at the phone mid-points of a recorded utterance.

    Parameters
    ----------
    space : SynthesisSpace
    Y : array [n, dY]
        The utterance's task-space trajectory (``ManifoldModel.transform_sequence``).
    phones : list of Phone
        Times from the utterance's first frame.

    Returns
    -------
    Targets
        The state of the recorded frame at each phone mid-point.
    """
    phones = check_phones(phones, "utterance labels")
    Y = np.asarray(Y)
    n = Y.shape[0]
    if n == 0:
        raise LipcapError("utterance has no frames")
    frames, which = midpoint_frames(phones, n, fps or space.fps)
    if not frames.size:
        raise LipcapError(f"utterance labels: no phone to aim at: all {len(phones)} segments are unknown ({UNKNOWN})")
    states = space.assign_states(Y[frames])
    return Targets(frames=frames, states=states, labels=[phones[i].label for i in which], n_frames=n)


def context_class(label: str | None) -> str:
    """The coarse class of a neighbouring phone that shapes a target's context.

    ``sil`` (silence or none), ``bilabial``, ``labiodental``, ``rounded``,
    ``open`` (open vowels), ``vowel`` (other vowels), ``other`` (other
    consonants): the lip-relevant distinctions of coarticulation.
    """
    if label is None or label == "sil" or label in SILENCES:
        return "sil"
    if label in BILABIALS:  # before the 39-class fold, which makes the closures pcl, bcl silence
        return "bilabial"
    if label in LABIODENTALS:
        return "labiodental"
    if label in ROUNDED:
        return "rounded"
    if label in _OPEN:
        return "open"
    if label in VOWELS:
        return "vowel"
    return "other"


def _key_phone(label):
    # the label itself (the 39-class fold would make the closures pcl, bcl silence), silences as one
    return "sil" if label in SILENCES else str(label)


def _fold_phone(label):
    if label == "sil":
        return label
    f = fold39(label)
    return f if f is not None else label


class PhoneTargetModel:
    """Targets from phone labels alone, chosen with their context.

    Parameters
    ----------
    min_instances : int, default 3
        A context level is used when it has at least this many training
        instances; otherwise the model backs off to the next level.
    max_candidates : int, default 48
        At most this many instances (those nearest the wanted duration) enter
        the medoid.
    shape_prior : float, default 3.0
        Weight, in instances, of the next coarser context level in each
        target's shape estimate (see Notes).

    Attributes
    ----------
    tables_ : list of dict
        Per level (triphone, classes of the neighbours, left class, phone),
        the training instances ``(state, y, duration)`` of each key.
    state_y_ : ndarray [K, dY]

    Notes
    -----
    For each phone of the utterance, with neighbours ``l`` and ``r`` (the
    labels themselves, the silences ``h# pau epi`` as one; silences for the
    utterance edges):

    1. candidate instances are the training phone mid-points with the same
       key at the first level that has ``min_instances`` of them:
       ``(l, p, r)``, then ``(class(l), p, class(r))``, then
       ``(class(l), p)``, then ``p``, then ``p``'s 39-class fold, then
       ``class(p)``. (Keys on the 39-class folds, as before, made the stop
       closures silence: a bilabial closure was matched with pauses.)
    2. among the candidates, the one whose phone duration is closest to the
       wanted duration is preferred (the velocity half of Y depends on the
       speaking rate), by weighting each candidate ``exp(-(Δd / 40 ms)^2)``;
    3. the target state is that of the candidate medoid (the instance with
       the least weighted sum of distances in Y to the other candidates), a
       state actually visited by the phone in that context; with a Markov
       model (``fit(space, markov)``), the medoid among the candidates whose
       states the previous target's state reaches in the frames between
       them, when there are any (checked for targets up to
       :attr:`REACH_CHECK_FRAMES` apart, where out-of-reach targets occur).

    An unseen phone falls back to the instances of the phones of its class.

    Each target also gets a shape (``F^x``) and a point in Y
    (``Targets.x``, ``Targets.y``): the duration-weighted mean of the
    recorded instances, level by level from the coarsest to the finest,
    each level's mean shrunk towards the coarser estimate with a prior of
    ``shape_prior`` instances (``(m * mean + prior * coarser) / (m + prior)``,
    ``m`` the Kish effective number). A mean minimises the expected error
    where a medoid picks one recording: on new sentences of the synthetic
    talker the lip vertex error of synthesis from labels fell from 1.81 to
    1.59 mm, and to 1.54 mm with the keys on the labels themselves (a mean
    at the first level with 3 instances: 1.66 mm; prior 1: the same within
    0.5 %, 10: about 4 % worse, on three held-out seeds).
    """

    LEVELS = ("triphone", "classes", "left_class", "phone", "phone_39", "class")
    #: Targets further apart than this many frames are not checked for reachability: on the
    #: 4,000-state model of 8 minutes (held-out seed 1) the check up to 4 frames removed 100 of
    #: the 134 fallbacks of 695 segments, with no limit 104, at twice the cost.
    REACH_CHECK_FRAMES = 4

    def __init__(self, *, min_instances: int = 3, max_candidates: int = 48, shape_prior: float = 3.0):
        self.min_instances = min_instances
        self.max_candidates = max_candidates
        self.shape_prior = shape_prior

    def fit(self, space, markov=None):
        """Collect the training phone instances of a :class:`SynthesisSpace`.

        Parameters
        ----------
        space : SynthesisSpace
        markov : TransitionModel, optional
            The Markov model the targets will be walked on (``Synthesiser.markov_``):
            each target's state is then chosen among those the previous
            target's state reaches in the frames between them (when any
            candidate is), so that the state path needs no fallback.
        """
        if markov is not None and markov.n_states_ != space.n_states:
            raise LipcapError(f"the Markov model has {markov.n_states_} states, the space {space.n_states}: not of this model")
        self.markov_ = markov
        if not space.training_phones:
            raise LipcapError(f"{space.source or 'model'}: the training data has no phone labels; targets from phones need them")
        tables = [defaultdict(list) for _ in self.LEVELS]
        Y = np.asarray(space.Y)
        n_total = Y.shape[0]
        fs = space.frame_sentence
        for start, phones in space.training_phones:
            sent = fs[start] if start < n_total else -1
            stop = start
            while stop < n_total and fs[stop] == sent:
                stop += 1
            n = stop - start
            if n <= 0:
                continue
            frames, which = midpoint_frames(phones, n, space.fps)
            for f, i in zip(frames, which):
                p = phones[i]
                lab = _key_phone(p.label)
                left = _key_phone(phones[i - 1].label) if i > 0 else "sil"
                right = _key_phone(phones[i + 1].label) if i + 1 < len(phones) else "sil"
                inst = (int(space.labels[start + f]), start + int(f), p.end - p.start)
                for t, key in zip(tables, self._keys(lab, left, right, p.label)):
                    t[key].append(inst)
        self.tables_ = [dict(t) for t in tables]
        self.Y_ = Y
        self.Fx_ = np.asarray(space.Fx)
        self._sorted = {}
        self.space_ = space
        return self

    @staticmethod
    def _keys(lab, left, right, raw):
        cl, cr = context_class(left), context_class(right)
        return [(left, lab, right), (cl, lab, cr), (cl, lab), (lab,), (_fold_phone(lab),), (context_class(raw),)]

    def _context(self, phones, i):
        p = phones[i]
        lab = _key_phone(p.label)
        left = _key_phone(phones[i - 1].label) if i > 0 else "sil"
        right = _key_phone(phones[i + 1].label) if i + 1 < len(phones) else "sil"
        return self._keys(lab, left, right, p.label)

    def _by_duration(self, level, key):
        """A key's instances sorted by phone duration: (durations, [F^x | Y] rows float64), built once."""
        k = (level, key)
        if k not in self._sorted:
            c = self.tables_[level].get(key) or []
            d = np.array([r[2] for r in c], np.float64)
            o = np.argsort(d, kind="stable")
            rows = np.array([r[1] for r in c], np.int64)[o]
            xy = np.concatenate([np.asarray(self.Fx_[rows], np.float64), np.asarray(self.Y_[rows], np.float64)], axis=1)
            self._sorted[k] = (d[o], xy)
        return self._sorted[k]

    def shape(self, phones, i):
        """Estimated ``F^x`` and Y of phone ``i``'s target: shrunk means over the context levels.

        At each level the ``max_candidates`` instances nearest the wanted
        duration enter (the coarse levels hold thousands).
        """
        keys = self._context(phones, i)
        dur = phones[i].end - phones[i].start
        x = y = None
        k = self.Fx_.shape[1]
        mc = max(1, self.max_candidates)
        for level in range(len(keys) - 1, -1, -1):  # coarsest first
            d, xy = self._by_duration(level, keys[level])
            if d.size == 0:
                continue
            j = int(np.searchsorted(d, dur))
            lo, hi = max(0, j - mc), min(d.size, j + mc)
            d, xy = d[lo:hi], xy[lo:hi]
            if d.size > mc:  # the nearest in duration, from the sorted neighbourhood
                keep = np.argpartition(np.abs(d - dur), mc - 1)[:mc]
                d, xy = d[keep], xy[keep]
            w = np.exp(-(((d - dur) / 0.04) ** 2)) + 1e-6
            m = float(w.sum() ** 2 / (w ** 2).sum())
            w /= w.sum()
            mxy = w @ xy
            mx, my = mxy[:k], mxy[k:]
            if x is None:
                x, y = mx, my
            else:
                lam = self.shape_prior
                x, y = (m * mx + lam * x) / (m + lam), (m * my + lam * y) / (m + lam)
        if x is None:  # no level has instances: those of the largest table
            c, _ = self.instances(phones, i)
            rows = np.array([r[1] for r in c])
            x, y = self.Fx_[rows].mean(0), self.Y_[rows].mean(0)
        return x, y

    def instances(self, phones, i):
        """The training instances used for phone ``i`` and the level they came from."""
        p = phones[i]
        lab = _key_phone(p.label)
        left = _key_phone(phones[i - 1].label) if i > 0 else "sil"
        right = _key_phone(phones[i + 1].label) if i + 1 < len(phones) else "sil"
        keys = self._keys(lab, left, right, p.label)
        for level, (t, key) in enumerate(zip(self.tables_, keys)):
            c = t.get(key, [])
            if len(c) >= self.min_instances or (level == len(keys) - 1 and c):
                return c, self.LEVELS[level]
        for t in self.tables_[::-1]:
            if t:
                return max(t.values(), key=len), "any"
        raise LipcapError("no training phone instances")

    def choose(self, phones, i, allowed=None):
        """The target state of phone ``i`` of an utterance.

        ``allowed`` (bool mask over states, optional): the medoid is taken
        among the candidates in allowed states when there are any.
        """
        cands, _ = self.instances(phones, i)
        dur = phones[i].end - phones[i].start
        states = np.array([c[0] for c in cands])
        rows = np.array([c[1] for c in cands])
        w = np.exp(-(((np.array([c[2] for c in cands]) - dur) / 0.04) ** 2)) + 1e-6
        if len(cands) > self.max_candidates:
            keep = np.argsort(-w, kind="stable")[: self.max_candidates]
            states, rows, w = states[keep], rows[keep], w[keep]
        P = self.Y_[rows].astype(np.float64)
        D = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=2)
        score = (D * w[None, :]).sum(axis=1) / w[:, None].ravel()
        if allowed is not None:
            ok = allowed[states]
            if ok.any():
                score = np.where(ok, score, np.inf)
        return int(states[int(np.argmin(score))])

    def targets(self, phones, n_frames: int | None = None, *, fps: float | None = None) -> Targets:
        """Targets of an utterance from its phone labels alone.

        Parameters
        ----------
        phones : list of Phone
        n_frames : int, optional
            Frames of the utterance (the end of the last phone by default).
        """
        phones = check_phones(phones, "utterance labels")
        fps = fps or self.space_.fps
        n = int(n_frames) if n_frames is not None else max(1, int(round(phones[-1].end * fps)))
        frames, which = midpoint_frames(phones, n, fps)
        if not frames.size:
            raise LipcapError(f"utterance labels: no phone to aim at: all {len(phones)} segments are unknown ({UNKNOWN})")
        states = []
        for j, i in enumerate(which):
            allowed = None
            if self.markov_ is not None and j > 0:  # a state the path can reach in the time given
                gap = int(frames[j] - frames[j - 1])
                if gap <= self.REACH_CHECK_FRAMES:
                    allowed = reachable_within(self.markov_, states[-1], gap)
            states.append(self.choose(phones, int(i), allowed))
        states = np.array(states, np.int64)
        shapes = [self.shape(phones, int(i)) for i in which]
        return Targets(frames=frames, states=states, labels=[phones[i].label for i in which], n_frames=n,
                       x=np.array([s[0] for s in shapes]), y=np.array([s[1] for s in shapes]))
