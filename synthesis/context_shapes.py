"""The shape of a target given its state *and* its phone.

A target is a state: a cell of the first few dimensions of Y. The frames
of one state share a point in those dimensions but not their shape: the
lips' other degrees of freedom (rounding, the lower lip's tuck, the spread
of the corners) live in further dimensions, and the phone being spoken is
what sets them. On the synthetic talker the mean shape of a target's state
is 1.0 mm (lip vertex error) from the recorded shape at that frame, and
the frames of the same state spoken in the same phone are 15 % closer.

:class:`ContextShapes` estimates each target's shape (``F^x``) and point
(Y) as the kernel-weighted mean of the training frames near its state that
were spoken in the same phone (folded to the 39 classes), shrunk towards
the state's mean. No well-kept library does this conditional kernel mean;
it is a few lines of NumPy.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from lipcap.errors import LipcapError
from lipcap.phones import fold39

__all__ = ["ContextShapes", "frame_phone_codes", "phone_key"]


def phone_key(label, *, fold: bool = False) -> str | None:
    """The key a phone label is matched on: the label itself, or (``fold``) its 39-class fold.

    Labels outside the TIMIT set (e.g. ``"sil"``, ARPAbet with stress) are
    matched as they are, lower-cased; ``None`` stays ``None``.
    """
    if label is None:
        return None
    lab = str(label)
    if not fold:
        return lab.lower()
    try:
        f = fold39(lab)
    except LipcapError:
        return lab.lower()
    return f if f is not None else lab.lower()


def frame_phone_codes(training_phones, n_frames: int, fps: float, *, fold: bool = False, frame_sentence=None):
    """Per training frame, a code of the phone spoken at it.

    Parameters
    ----------
    training_phones : list of (int, list of Phone)
        Each labelled training sentence's first frame and phones (times from
        the sentence's start).
    n_frames : int
    fps : float
    fold : bool, keyword-only
        Code the 39-class folds of the labels (:func:`phone_key`).
    frame_sentence : array [n_frames] int, keyword-only, optional
        Sentence of every frame: a phone is cut at its sentence's last frame
        (labels running past the frames never label the next sentence).

    Returns
    -------
    codes : ndarray [n_frames] int32
        Index into ``names``; -1 for unlabelled frames.
    names : list of str
    """
    codes = np.full(int(n_frames), -1, np.int32)
    names: dict[str, int] = {}
    # the first frame after each run of one sentence's frames
    ends = None if frame_sentence is None else np.r_[np.flatnonzero(np.diff(np.asarray(frame_sentence))) + 1, n_frames]
    for start, phones in training_phones:
        stop = int(n_frames)
        if ends is not None and 0 <= start < n_frames:
            stop = int(ends[np.searchsorted(ends, start, side="right")])
        for p in phones:
            key = phone_key(p.label, fold=fold)
            c = names.setdefault(key, len(names))
            a = int(start + round(p.start * fps))
            b = int(start + round(p.end * fps))
            codes[max(a, 0) : min(b, stop)] = c
    return codes, list(names)


class ContextShapes:
    """Target shapes and points conditioned on the state and the phone.

    Parameters
    ----------
    prior_weight : float, default 1.0
        Weight, in frames, of the state's mean: the estimate is
        ``(m * phone_mean + prior_weight * state_mean) / (m + prior_weight)``
        with ``m`` the effective number (Kish) of the weighted frames.
    max_frames : int, default 64
        Frames averaged per target (the nearest to the state's centre).

    Notes
    -----
    The candidate frames of a target in state ``s`` spoken in phone ``p``
    are the training frames of the states nearest ``s`` (the same candidate
    sets as :class:`~synthesis.exemplars.TransitionExemplars`, about 800
    frames) labelled with ``p`` itself, or, when there are none, with a
    phone of ``p``'s 39-class fold. (The fold alone merges the stop closures
    with silence: a bilabial closure, lips shut, would be averaged with
    silence and the other closures; with the labels themselves first the
    error at /bcl, pcl/ targets of new sentences fell from 0.98-1.20 to
    0.56-0.57 mm.) Each gets the weight
    ``exp(-|Y_j - c_s|^2 / h^2)`` (``c`` the state centres, ``h`` the
    exemplars' kernel width). In Y the estimate keeps the state's mean in
    the dimensions the states are cells of (there the phone's frames lie
    off-centre: on new sentences the Y error of ``default`` was 9 % higher
    with them) and takes the phone's in the others. A target without a phone
    label, or a phone with no candidate frame, keeps its state's mean. The estimate depends on
    ``(s, p)`` only and is cached.
    """

    def __init__(self, *, prior_weight: float = 1.0, max_frames: int = 64):
        self.prior_weight = prior_weight
        self.max_frames = max_frames

    def fit(self, space, exemplars, state_x, state_y):
        """Index the training frames of a :class:`SynthesisSpace` by phone.

        Parameters
        ----------
        space : SynthesisSpace
        exemplars : TransitionExemplars (fitted on ``space``)
            Provides the candidate frames of each state and the kernel width.
        state_x, state_y : array [K, k], [K, dY]
            Each state's mean ``F^x`` and Y (the prior).
        """
        self.codes_, self.folded_codes_, self.names_ = [], [], []
        for fold in (False, True):
            codes, names = frame_phone_codes(space.training_phones, space.n_frames, space.fps, fold=fold,
                                             frame_sentence=space.frame_sentence)
            self.codes_.append(codes)
            self.names_.append({n: i for i, n in enumerate(names)})
        self.exemplars_ = exemplars
        self.state_x_ = np.asarray(state_x, np.float64)
        self.state_y_ = np.asarray(state_y, np.float64)
        self.Fx_ = np.asarray(space.Fx)
        self.Y_ = np.asarray(space.Y)
        self._shape = lru_cache(maxsize=65536)(self._estimate)
        return self

    def _estimate(self, s: int, label: str):
        ex = self.exemplars_
        cand = ex.candidates_[s]
        for level, fold in enumerate((False, True)):  # the label itself, then its 39-class fold
            code = self.names_[level].get(phone_key(label, fold=fold), -1)
            if code >= 0:
                sel = cand[self.codes_[level][cand] == code]
                if sel.size:
                    cand = sel
                    break
        else:
            return self.state_x_[s], self.state_y_[s], 0.0
        d2 = ((ex.Y3_[cand] - ex.centres_[s]) ** 2).sum(axis=1)
        if cand.size > self.max_frames:
            keep = np.argpartition(d2, self.max_frames)[: self.max_frames]
            cand, d2 = cand[keep], d2[keep]
        w = np.exp(-(d2 - d2.min()) / ex.h_ ** 2)
        m = float(w.sum() ** 2 / (w ** 2).sum())
        w /= w.sum()
        lam = self.prior_weight
        x = (m * (w @ self.Fx_[cand].astype(np.float64)) + lam * self.state_x_[s]) / (m + lam)
        y = (m * (w @ self.Y_[cand].astype(np.float64)) + lam * self.state_y_[s]) / (m + lam)
        # the state pins the dimensions it is a cell of: there its own mean is the better estimate
        # (the phone's frames lie off-centre in the cell; held-out Y error 9 % lower)
        d = ex.dims_
        y[:d] = self.state_y_[s, :d]
        return x, y, m

    def shapes(self, targets):
        """Estimated ``F^x`` and Y of every target.

        Parameters
        ----------
        targets : Targets
            States, and phone labels (``targets.labels``; targets without
            labels keep their states' means).

        Returns
        -------
        x : ndarray [m, k] float64
        y : ndarray [m, dY] float64
        matched : float
            Fraction of targets whose phone had frames near their state.
        """
        labels = list(targets.labels) if targets.labels is not None else []
        if len(labels) != targets.states.size:
            labels = [None] * targets.states.size
        xs, ys, hits = [], [], 0
        for s, lab in zip(targets.states, labels):
            if lab is None:
                x, y, m = self.state_x_[s], self.state_y_[s], 0.0
            else:
                x, y, m = self._shape(int(s), str(lab))
            hits += m > 0
            xs.append(x)
            ys.append(y)
        return np.array(xs), np.array(ys), hits / max(1, targets.states.size)
