"""What synthesis needs from a fitted manifold model, in one place.

:class:`SynthesisSpace` holds the training frames' task-space points ``Y``,
their PCA parameters ``F^x``, their K-means states and sentences, the PCA
basis, the mesh topology and the training phone labels.
:func:`from_manifold` builds it from a ``manifold.ManifoldModel`` (loaded
with :meth:`manifold.ManifoldModel.load`, the one reader of a model
folder); tests and other tools may build one directly from arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from lipcap.errors import LipcapError

__all__ = ["SynthesisSpace", "from_manifold", "load_space"]


@dataclass
class SynthesisSpace:
    """Arrays of a fitted manifold that synthesis reads.

    Attributes
    ----------
    Y : ndarray [N, dY]
        Task-space point of every training frame.
    Fx : ndarray [N, k]
        PCA parameters of every training frame (mm, the basis ``components``).
    labels : ndarray [N] int
        K-means state of every training frame.
    frame_sentence : ndarray [N] int
        Training sentence of every frame (transitions never cross them).
    mean : ndarray [3V]
    components : ndarray [k, 3V]
        ``frame = mean + Fx @ components`` (mm, stabilised face frame).
    faces : ndarray [T, 3] int
    groups : dict of str to int ndarray
    frames : callable, optional
        ``frames(indices) -> [m, V, 3]`` stabilised training frames ``F``
        (mm); without it meshes are rebuilt from ``Fx``.
    transform : callable, optional
        ``transform(vertices [n, V, 3], slices) -> Y [n, dY]``: the task-space
        points of new frames (stabilised inside), needed for evaluation.
    stabilise : callable, optional
        ``stabilise(vertices) -> vertices`` in the model's face frame.
    assign : callable, optional
        ``assign(Y) -> states``; nearest state centre by default.
    training_phones : list of (int, list of Phone), optional
        For each training sentence with labels, its first frame and phones.
    centres : ndarray [K, d], optional
        State centres in the first ``d`` dimensions of Y.
    fps : float
    """

    Y: np.ndarray
    Fx: np.ndarray
    labels: np.ndarray
    frame_sentence: np.ndarray
    mean: np.ndarray
    components: np.ndarray
    faces: np.ndarray
    groups: dict
    frames: Callable | None = None
    transform: Callable | None = None
    stabilise: Callable | None = None
    assign: Callable | None = None
    training_phones: list = field(default_factory=list)
    centres: np.ndarray | None = None
    transition_counts: object = None
    explained_variance: np.ndarray | None = None
    fps: float = 60.0
    source: str = ""

    #: Fraction of the recovered X variance the meshes of ``meshes_from_x`` keep.
    MESH_VARIANCE = 1.0 - 1e-6

    def __post_init__(self):
        self.Y = np.asarray(self.Y)
        self.Fx = np.asarray(self.Fx)
        self.labels = np.asarray(self.labels, np.int64)
        self.frame_sentence = np.asarray(self.frame_sentence, np.int64)
        n = self.Y.shape[0]
        for name in ("Fx", "labels", "frame_sentence"):
            if getattr(self, name).shape[0] != n:
                raise LipcapError(f"{self.source or 'model'}: {name} has {getattr(self, name).shape[0]} rows for {n} frames")
        self.n_states = int(self.labels.max()) + 1 if self.centres is None else int(len(self.centres))
        if self.centres is None:
            self.centres = self.state_means(self.Y)
        self.n_vertices = int(np.asarray(self.mean).size // 3)
        k = self.Fx.shape[1]
        if self.explained_variance is not None and np.size(self.explained_variance) >= 1:
            ev = np.asarray(self.explained_variance, np.float64)[:k]
            c = np.cumsum(ev) / max(ev.sum(), 1e-300)
            k = int(min(k, np.searchsorted(c, self.MESH_VARIANCE) + 1))
        self.n_mesh_components = max(1, k)
        self._basis = None

    @property
    def n_frames(self) -> int:
        return int(self.Y.shape[0])

    def state_means(self, values) -> np.ndarray:
        """Mean of ``values`` [N, ...] over the frames of every state ([K, ...])."""
        values = np.asarray(values, np.float64)
        K = self.n_states if hasattr(self, "n_states") else int(self.labels.max()) + 1
        flat = values.reshape(values.shape[0], -1)
        s = np.zeros((K, flat.shape[1]))
        np.add.at(s, self.labels, flat)
        c = np.bincount(self.labels, minlength=K).astype(np.float64)
        out = s / np.maximum(c, 1)[:, None]
        return out.reshape((K,) + values.shape[1:])

    def assign_states(self, Y) -> np.ndarray:
        """States of task-space points (the model's rule, else the nearest centre)."""
        Y = np.atleast_2d(np.asarray(Y, np.float64))
        if self.assign is not None:
            return np.asarray(self.assign(Y), np.int64)
        C = np.asarray(self.centres, np.float64)
        return cKDTree(C).query(Y[:, : C.shape[1]])[1].astype(np.int64)

    def meshes_from_x(self, Fx) -> np.ndarray:
        """``mean + Fx @ components`` as [n, V, 3] float32.

        Only the leading ``n_mesh_components`` components are used: those
        holding all but 1e-6 of the recovered variance of X (all of them
        without ``explained_variance``); the rest change a mesh by less than
        the float32 rounding of its coordinates in practice and cost most of
        the time.
        """
        Fx = np.atleast_2d(np.asarray(Fx, np.float32))
        k = min(Fx.shape[1], self.n_mesh_components)
        if self._basis is None or self._basis[0].shape[0] != k:
            self._basis = (np.ascontiguousarray(np.asarray(self.components[:k], np.float32)),
                           np.asarray(self.mean, np.float32).ravel())
        B, mu = self._basis
        out = np.ascontiguousarray(Fx[:, :k]) @ B
        out += mu  # in place: a second [n, 3V] temporary costs more than the product itself
        return out.reshape(Fx.shape[0], -1, 3)

    def read_frames(self, indices) -> np.ndarray:
        """Stabilised training frames ``F[indices]`` [m, V, 3] (from ``Fx`` when no reader)."""
        indices = np.asarray(indices, np.int64)
        if self.frames is not None:
            return np.asarray(self.frames(indices), np.float32)
        return self.meshes_from_x(self.Fx[indices])


def from_manifold(model, *, source: str = "") -> SynthesisSpace:
    """Build a :class:`SynthesisSpace` from a fitted or loaded ``manifold.ManifoldModel``.

    Everything comes from the model itself (its Markov states, its stored
    training phone labels); nothing reads the training sequences. Training
    meshes are rebuilt from ``Fx`` through the PCA basis
    (:meth:`SynthesisSpace.meshes_from_x`).
    """
    return SynthesisSpace(
        Y=model.Y_,
        Fx=model.Fx_,
        labels=model.markov_labels_,  # the Markov states synthesis walks (finer than the figures' states)
        frame_sentence=model.frame_sentence_,
        mean=model.mean_,
        components=model.components_,
        faces=model.faces_,
        groups={k: np.asarray(v) for k, v in model.groups_.items()},
        transform=model.transform_sequence,
        stabilise=model.stabilise,
        assign=model.predict_markov_states,
        training_phones=model.training_phones(),
        centres=model.markov_centers_,
        explained_variance=model.explained_variance_,
        fps=float(model.fps_),
        source=source,
    )


def load_space(path) -> SynthesisSpace:
    """Load a manifold model folder and wrap it (one-line error if it is not one)."""
    path = Path(path)
    if not path.exists():
        raise LipcapError(f"{path}: no manifold model here (not found)")
    from manifold.model import ManifoldModel  # lazy: NumPy-heavy, kept out of ``lipcap --help``

    return from_manifold(ManifoldModel.load(path), source=str(path))
