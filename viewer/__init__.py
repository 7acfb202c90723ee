"""Viewer: replay of mesh sequences with VTK (pyvista), interactive or offscreen.

The public names below are imported on first use, so that ``lipcap --help``
does not load VTK::

    from viewer import Scene, open_sequences, save
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Scene": "viewer.scene",
    "open_sequences": "viewer.timeline",
    "Timeline": "viewer.timeline",
    "phone_at": "viewer.timeline",
    "vertex_error": "viewer.errormap",
    "sequence_error_range": "viewer.errormap",
    "save": "viewer.offscreen",
    "write_video": "viewer.offscreen",
    "write_gif": "viewer.offscreen",
    "write_png": "viewer.offscreen",
    "write_contact_sheet": "viewer.offscreen",
    "write_html": "viewer.offscreen",
    "ManifoldView": "viewer.manifold_panel",
    "load_manifold": "viewer.manifold_panel",
    "trajectory_for": "viewer.manifold_panel",
    "knn_log_density": "viewer.manifold_panel",
    "Player": "viewer.player",
    "Clock": "viewer.player",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'viewer' has no attribute {name!r}") from None
    return getattr(importlib.import_module(module), name)


def __dir__():
    return __all__
