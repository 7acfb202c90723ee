"""Rigid stabilisation: remove head motion before any shape model is built.

Every frame is aligned to one reference shape of the ``upper_face`` vertex
group (forehead, nose bridge: the parts that do not move with speech) by
the least-squares rigid transform (Kabsch / orthogonal Procrustes). The
reference itself is the generalised-Procrustes mean of a sample of frames,
posed like their average so the face frame (x left, y up, z out) is kept.

The transforms are stored per frame, so the stabilised frames never need to
be written out: :class:`StabilisedFrames` reads the source sequences in
chunks and applies them on the fly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lipcap.errors import LipcapError
from lipcap.geometry import rigid_fit

from ._blas import single_thread

__all__ = ["kabsch", "apply_rigid", "procrustes_reference", "StabilisedFrames", "SourceRange"]


def kabsch(points, reference, *, weights=None):
    """Least-squares rigid transforms taking each point set onto a reference: :func:`lipcap.geometry.rigid_fit`.

    Parameters
    ----------
    points : array [n, m, 3] or [m, 3]
        Corresponding points of ``n`` frames.
    reference : array [m, 3]
    weights : array [m], optional

    Returns
    -------
    R : ndarray [n, 3, 3] float64
        Proper rotations (det +1).
    t : ndarray [n, 3] float64
        Translations, so that ``points @ R.T + t`` is closest to ``reference``.
    """
    with single_thread():  # OpenBLAS's threads spin on the many small SVDs (see ._blas)
        return rigid_fit(points, reference, weights=weights)


def _rigid_kernel():
    import numba

    @numba.njit(cache=True, nogil=True)
    def kernel(v, R, t, mean, out):
        n, V = v.shape[0], v.shape[1]
        for f in range(n):
            r00, r01, r02 = np.float64(R[f, 0, 0]), np.float64(R[f, 0, 1]), np.float64(R[f, 0, 2])
            r10, r11, r12 = np.float64(R[f, 1, 0]), np.float64(R[f, 1, 1]), np.float64(R[f, 1, 2])
            r20, r21, r22 = np.float64(R[f, 2, 0]), np.float64(R[f, 2, 1]), np.float64(R[f, 2, 2])
            t0, t1, t2 = np.float64(t[f, 0]), np.float64(t[f, 1]), np.float64(t[f, 2])
            for j in range(V):
                x, y, z = np.float64(v[f, j, 0]), np.float64(v[f, j, 1]), np.float64(v[f, j, 2])
                out[f, 3 * j] = r00 * x + r01 * y + r02 * z + t0 - mean[3 * j]
                out[f, 3 * j + 1] = r10 * x + r11 * y + r12 * z + t1 - mean[3 * j + 1]
                out[f, 3 * j + 2] = r20 * x + r21 * y + r22 * z + t2 - mean[3 * j + 2]

    return kernel


_KERNEL = None


def apply_rigid(vertices, R, t, *, mean=None):
    """Apply per-frame rigid transforms: ``vertices @ R.T + t`` (minus ``mean``).

    Parameters
    ----------
    vertices : array [n, V, 3]
    R : array [n, 3, 3]
    t : array [n, 3]
    mean : array [3V], optional
        Subtracted from the flattened result (the centred rows of F).

    Returns
    -------
    ndarray [n, V, 3] float32, or [n, 3V] float32 with ``mean``

    Notes
    -----
    A numba kernel (one pass over memory, float64 arithmetic, float32
    result): 7x faster than NumPy's strided elementwise form, and a frame's
    result does not depend on the block it is read in.
    """
    global _KERNEL
    if _KERNEL is None:
        _KERNEL = _rigid_kernel()
    v = np.asarray(vertices, dtype=np.float32)
    n, V = v.shape[0], v.shape[1]
    m = np.zeros(3 * V) if mean is None else np.ascontiguousarray(mean, dtype=np.float64)
    out = np.empty((n, 3 * V), np.float32)
    if n:
        _KERNEL(v, np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64), m, out)
    return out if mean is not None else out.reshape(n, V, 3)


def procrustes_reference(points, *, n_iter: int = 5):
    """Generalised Procrustes mean of point sets, posed like their average.

    Parameters
    ----------
    points : array [n, m, 3]
    n_iter : int

    Returns
    -------
    ndarray [m, 3] float64
    """
    P = np.asarray(points, dtype=np.float64)
    ref = P[0].copy()
    for _ in range(n_iter):
        R, t = kabsch(P, ref)
        aligned = np.einsum("nmj,nij->nmi", P, R) + t[:, None]
        ref = aligned.mean(axis=0)
    # pose the mean shape like the average raw frame, keeping the data's face frame
    R, t = kabsch(ref, P.mean(axis=0))
    return ref @ R.T + t


@dataclass
class SourceRange:
    """Frames ``start:stop`` of the model come from ``path`` frames ``0:stop-start``."""

    path: str
    start: int
    stop: int


class StabilisedFrames:
    """Stabilised frames of one or more mesh sequences, read in chunks.

    Parameters
    ----------
    sequences : list of MeshSequence
        Same topology (vertex count, faces) required.
    group : str
        Vertex group used for the rigid fit.

    Attributes
    ----------
    n_frames, n_vertices : int
    reference_ : ndarray [m, 3]  the reference ``upper_face`` shape
    R_, t_ : ndarray [N, 3, 3], [N, 3]  per-frame transforms (after :meth:`fit`)
    residual_mm_ : ndarray [N] float32  RMS residual of the group after alignment
    mean_ : ndarray [3V] float64  mean stabilised frame (after :meth:`fit`)
    """

    def __init__(self, sequences, *, group: str = "upper_face"):
        if not sequences:
            raise LipcapError("no mesh sequences given")
        self.sequences = list(sequences)
        first = self.sequences[0]
        for s in self.sequences[1:]:
            if s.n_vertices != first.n_vertices or s.faces.shape != first.faces.shape or not np.array_equal(s.faces, first.faces):
                raise LipcapError(
                    f"{s.path}: topology differs from {first.path} ({s.n_vertices} vertices / {s.faces.shape[0]} faces vs "
                    f"{first.n_vertices} / {first.faces.shape[0]}); all sequences of one model must share one mesh"
                )
        self.group_name = group
        self.group = first.group(group)
        for s in self.sequences[1:]:
            if not np.array_equal(s.group(group), self.group):
                raise LipcapError(f"{s.path}: vertex group {group!r} differs from that of {first.path}")
        if self.group.size < 3:
            raise LipcapError(f"{first.path / 'meta.json'}: vertex group {group!r} has {self.group.size} vertices, a rigid fit needs 3")
        self.offsets = np.cumsum([0] + [s.n_frames for s in self.sequences])
        self.n_frames = int(self.offsets[-1])
        self.n_vertices = first.n_vertices

    @property
    def n_features(self) -> int:
        return 3 * self.n_vertices

    def sources(self) -> list[SourceRange]:
        return [SourceRange(str(s.path), int(a), int(b)) for s, a, b in zip(self.sequences, self.offsets[:-1], self.offsets[1:])]

    def _raw_chunks(self, size):
        for s, off in zip(self.sequences, self.offsets[:-1]):
            for a in range(0, s.n_frames, size):
                block = s.read(a, a + size)  # a file read: the memmap's pages would stay resident
                yield s, int(off) + a, block

    def fit(self, *, chunk_size: int = 1024, n_reference: int = 400, progress: bool = False, on_block=None):
        """Compute the reference, the per-frame transforms and the mean frame.

        One pass over the data; a frame with NaN or inf vertices is an error
        naming the sequence and frame. ``on_block(start, frames)``, if given,
        sees every stabilised (not yet centred) block [b, 3V] float32, so that
        other work can share the pass.
        """
        from tqdm import tqdm

        if self.n_frames == 0:
            raise LipcapError(f"{self.sequences[0].path}: the sequence has no frames")
        # reference from an even sample of frames
        idx = np.unique(np.linspace(0, self.n_frames - 1, min(n_reference, self.n_frames)).astype(np.int64))
        sample = np.stack([self._read_raw(int(i))[self.group] for i in idx])
        if not np.isfinite(sample).all():
            bad = int(idx[np.flatnonzero(~np.isfinite(sample).reshape(len(idx), -1).all(1))[0]])
            self._raise_nonfinite(bad)
        self.reference_ = procrustes_reference(sample)
        self.R_ = np.empty((self.n_frames, 3, 3))
        self.t_ = np.empty((self.n_frames, 3))
        self.residual_mm_ = np.empty(self.n_frames, np.float32)
        total = np.zeros((self.n_vertices, 3))
        with tqdm(total=self.n_frames, desc="stabilise", unit="frame", disable=None if progress else True, leave=False) as bar:
            for s, a, block in self._raw_chunks(chunk_size):
                fin = np.isfinite(block).reshape(block.shape[0], -1).all(1)
                if not fin.all():
                    self._raise_nonfinite(a + int(np.flatnonzero(~fin)[0]))
                R, t = kabsch(block[:, self.group], self.reference_)
                b = slice(a, a + block.shape[0])
                self.R_[b], self.t_[b] = R, t
                out = apply_rigid(block, R, t)
                self.residual_mm_[b] = np.sqrt(((out[:, self.group] - self.reference_) ** 2).sum(-1).mean(-1))
                total += out.sum(axis=0, dtype=np.float64)
                if on_block is not None:
                    on_block(a, out.reshape(out.shape[0], -1))
                bar.update(block.shape[0])
        self.mean_ = (total / self.n_frames).reshape(-1)
        return self

    def _raise_nonfinite(self, frame):
        k = int(np.searchsorted(self.offsets, frame, side="right") - 1)
        s = self.sequences[k]
        raise LipcapError(f"{s.path / 'vertices.npy'}: frame {frame - int(self.offsets[k])} has NaN or infinite vertex coordinates")

    def _read_raw(self, i):
        k = int(np.searchsorted(self.offsets, i, side="right") - 1)
        return np.asarray(self.sequences[k].vertices[i - int(self.offsets[k])], dtype=np.float32)

    def chunks(self, size: int = 1024, *, centred: bool = True):
        """Yield ``(start, block)``: stabilised frames flattened to [b, 3V] float32.

        With ``centred`` the mean frame is subtracted.
        """
        mean = self.mean_.astype(np.float32).astype(np.float64) if centred else np.zeros(self.n_features)
        for _, a, block in self._raw_chunks(size):
            b = slice(a, a + block.shape[0])
            yield a, apply_rigid(block, self.R_[b], self.t_[b], mean=mean)
