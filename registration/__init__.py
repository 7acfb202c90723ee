"""Registration: marker tracking in the colour cameras and dense template registration.

The public names below are imported on first use (PEP 562), so that
``import registration`` stays cheap and ``lipcap --help`` fast::

    from registration import register_take, read_template
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "register_take": "registration.take",
    "read_template": "registration.layout",
    "write_template": "registration.layout",
    "Template": "registration.layout",
    "wrap_template": "registration.wrap",
    "track_markers": "registration.track",
    "register_to_surface": "registration.dense",
    "TemplateOptions": "registration.options",
    "RegisterOptions": "registration.options",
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
