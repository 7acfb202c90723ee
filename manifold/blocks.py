"""Block tasks of the out-of-core manifold build, runnable on any executor.

The landmark route of the task space (:class:`manifold.distance.TaskSpace`)
and the PCA passes over the stabilised frames (:mod:`manifold.empca`) are
sums over row blocks. Each block is one task here: a pure, picklable
function of a dict of plain values whose arrays are ``.npy`` files named by
absolute path, opened memory-mapped inside the task and closed when it
returns, so that a task runs the same in this process, in a pool worker or
on a Dask worker of a shared filesystem, and no process keeps more than
one block of a large array mapped (the pages of a mapping count in its
resident memory for as long as it is open).

:func:`run_blocks` runs a list of tasks in this process (``executor``
None, the default: the products are BLAS-bound and use every core
already) or on an executor (:func:`lipcap.parallel.run_tasks`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.errors import LipcapError

__all__ = ["save_block_input", "distance_block", "gram_block", "project_block", "pca_pass_block",
           "pca_project_block", "run_blocks", "row_blocks"]


def row_blocks(n: int, size: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of consecutive blocks of ``size`` rows covering ``n``."""
    size = max(1, int(size))
    return [(a, min(n, a + size)) for a in range(0, int(n), size)]


def save_block_input(folder, name: str, array) -> str:
    """Write ``array`` as ``folder/name.npy`` for the tasks to open; its absolute path."""
    p = (Path(folder) / f"{name}.npy").resolve()
    np.save(p, np.ascontiguousarray(array), allow_pickle=False)
    return str(p)


def _open(path, mode="r"):
    return np.load(path, mmap_mode=mode, allow_pickle=False)


def distance_block(task: dict):
    """Rows ``start:stop`` of the distances from the rows of G to the reference rows, into a memmapped file.

    Parameters
    ----------
    task : dict
        ``g`` (path of G [n, d] float64), ``ref`` (path of the reference rows
        [M, d] float64), ``out`` (path of the [n, M] float32 ``.npy`` being
        filled), ``start``, ``stop``.

    Returns
    -------
    colsum : ndarray [M] float64
        Column sums of the block's distances (as stored).
    sumsq : float
        Sum of their squares.
    """
    from .distance import pairwise_distances

    a, b = int(task["start"]), int(task["stop"])
    G = _open(task["g"])
    ref = np.asarray(_open(task["ref"]))
    out = _open(task["out"], "r+")
    try:
        _, colmean, sumsq = pairwise_distances(G[a:b], ref, out=out[a:b], stats=True)
        out.flush()
    finally:
        del out
    return colmean * (b - a), sumsq


def gram_block(task: dict):
    """``(D_b - m)^T (D_b - m)`` [M, M] float64 of rows ``start:stop`` of the memmapped distances ``d``.

    ``mean`` is the path of the column means m [M].
    """
    a, b = int(task["start"]), int(task["stop"])
    D = _open(task["d"])
    m = np.load(task["mean"], allow_pickle=False)
    blk = np.asarray(D[a:b], np.float64)
    blk -= m
    return blk.T @ blk


def project_block(task: dict):
    """``D_b ** power @ basis`` [b, k] float64 of rows ``start:stop`` of the memmapped distances ``d``.

    ``basis`` is the path of the basis [M, k]; the centring offset is
    removed by the caller (one subtraction for all rows).
    """
    a, b = int(task["start"]), int(task["stop"])
    D = _open(task["d"])
    basis = np.load(task["basis"], allow_pickle=False)
    blk = np.asarray(D[a:b], np.float64)
    if int(task.get("power", 1)) == 2:
        blk *= blk
    return blk @ basis


def _stabilised_rows(task: dict, a: int, b: int):
    """Stabilised, centred frames a:b [n, 3V] float32 of the sequences of ``task``, read from their files."""
    from lipcap.meshseq import MeshSequence

    from .stabilise import apply_rigid

    offsets = [int(o) for o in task["offsets"]]
    R = _open(task["R"])
    t = _open(task["t"])
    mean = np.load(task["mean"], allow_pickle=False)
    parts = []
    for path, o0, o1 in zip(task["sequences"], offsets[:-1], offsets[1:]):
        lo, hi = max(a, o0), min(b, o1)
        if lo >= hi:
            continue
        v = MeshSequence(path).read(lo - o0, hi - o0)
        parts.append(apply_rigid(v, np.asarray(R[lo:hi]), np.asarray(t[lo:hi]), mean=mean))
    if not parts:
        raise LipcapError(f"frames {a}:{b} are outside the {offsets[-1]} training frames")
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def pca_pass_block(task: dict):
    """One block of a PCA pass: ``S_b = Y_b^T (Y_b C)``, ``Z_b = Y_b C`` and ``|Y_b|^2``.

    ``task``: ``sequences`` (absolute paths), ``offsets`` (their first
    training frames, and the total), ``R``, ``t`` (paths of the rigid
    transforms), ``mean`` (path of the float64 mean the frames are centred
    by), ``C`` (path of the float32 basis [3V, p]), ``start``, ``stop``,
    ``sum_squares``.

    Returns
    -------
    S : ndarray [3V, p] float64
    Z : ndarray [b, p] float32
    ss : float
    """
    a, b = int(task["start"]), int(task["stop"])
    Y = _stabilised_rows(task, a, b)
    C = np.load(task["C"], allow_pickle=False)
    Z = Y @ C
    S = (Z.T @ Y).T.astype(np.float64)
    ss = float(np.einsum("ij,ij->", Y, Y, dtype=np.float64)) if task.get("sum_squares", True) else 0.0
    return S, Z, ss


def pca_project_block(task: dict):
    """``Y_b @ C`` [b, p] float64, in float64: the exact projections on the leading components.

    ``task`` as :func:`pca_pass_block`, ``C`` a float64 basis [3V, p].
    """
    a, b = int(task["start"]), int(task["stop"])
    Y = _stabilised_rows(task, a, b)
    C = np.load(task["C"], allow_pickle=False)
    return Y.astype(np.float64) @ C


def run_blocks(fn, tasks, *, executor=None, desc: str = "", progress: bool = False) -> list:
    """``fn(task)`` of every task, in order: in this process, or on ``executor``.

    Raises
    ------
    LipcapError
        The first failed task, in one line naming its rows.
    """
    tasks = list(tasks)
    if executor is None:
        from tqdm import tqdm

        out = []
        for t in tqdm(tasks, desc=desc, unit="block", disable=None if progress else True, leave=False):
            out.append(fn(t))
        return out
    from lipcap.parallel import raise_first_failure, run_tasks

    results = run_tasks(fn, tasks, executor=executor, desc=desc, progress=progress)
    raise_first_failure(results, lambda t, n: f"{desc or fn.__name__}: rows {t['start']}:{t['stop']} failed "
                                             f"({n} of {len(tasks)} blocks)")
    return [r for _, r, _ in results]
