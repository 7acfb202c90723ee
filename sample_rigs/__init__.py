"""Sample rigs: a synthetic talker and rendered stereo capture rigs with exact ground truth.

The public names below are imported on first use (PEP 562), so that
``import sample_rigs`` stays cheap and ``lipcap --help`` fast::

    from sample_rigs import generate, render_take, render_board_session
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "generate": "sample_rigs.speech",
    "render_take": "sample_rigs.take",
    "render_board_session": "sample_rigs.boards",
    "default_rig": "sample_rigs.rig",
    "read_projectors": "sample_rigs.rig",
    "build_face": "sample_rigs.face",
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
