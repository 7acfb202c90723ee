"""Manifold: EM-PCA, the shape+velocity matrix G, the task space Y and its structure.

``from manifold import ManifoldModel`` is the entry point; the steps live in
small modules (:mod:`manifold.stabilise`, :mod:`manifold.empca`,
:mod:`manifold.gmatrix`, :mod:`manifold.distance`, :mod:`manifold.states`,
:mod:`manifold.tangent`, :mod:`manifold.phones`). The public names below are
imported on first use (PEP 562), so that ``lipcap --help`` does not load the
NumPy-heavy modules.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ManifoldModel": "manifold.model",
    "ManifoldOptions": "manifold.options",
    "write_report": "manifold.report",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    return getattr(importlib.import_module(module), name)


def __dir__():
    return __all__
