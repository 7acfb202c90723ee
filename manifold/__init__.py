"""Manifold: EM-PCA, the shape+velocity matrix G, the task space Y and its structure.

``from manifold import ManifoldModel`` is the entry point; the steps live in
small modules (:mod:`manifold.stabilise`, :mod:`manifold.empca`,
:mod:`manifold.gmatrix`, :mod:`manifold.distance`, :mod:`manifold.states`,
:mod:`manifold.tangent`, :mod:`manifold.phones`).
"""

__all__ = ["ManifoldModel"]


def __getattr__(name):  # lazy, so that ``lipcap --help`` does not import NumPy-heavy modules
    if name == "ManifoldModel":
        from .model import ManifoldModel

        return ManifoldModel
    raise AttributeError(f"module 'manifold' has no attribute {name!r}")
