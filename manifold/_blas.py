"""Single-threaded dense factorisations.

OpenBLAS's threaded QR / eigensolvers on tall-skinny and small matrices
spin-wait badly when the cores are shared (measured 0.5 s for a 372 x 40 QR
that takes 0.3 ms on one thread); matrix products stay multi-threaded.
"""

from __future__ import annotations

import contextlib

import numpy as np

__all__ = ["single_thread", "qr", "eigh", "lstsq"]


@contextlib.contextmanager
def single_thread():
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - comes with scikit-learn
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def qr(A):
    """Reduced QR, single-threaded."""
    with single_thread():
        return np.linalg.qr(A)


def eigh(A):
    with single_thread():
        return np.linalg.eigh(A)


def lstsq(A, b):
    with single_thread():
        return np.linalg.lstsq(A, b, rcond=None)
