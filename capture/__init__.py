"""Capture: calibration of the camera rig and speckle stereo reconstruction.

The public names below are imported on first use (PEP 562), so that
``import capture`` stays cheap and ``lipcap --help`` fast::

    from capture import calibrate_folder, reconstruct_take, match_stereo
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "calibrate_folder": "capture.calibrate",
    "write_report": "capture.calib_report",
    "reconstruct_take": "capture.reconstruct",
    "match_stereo": "capture.match",
    "StereoResult": "capture.match",
    "sgbm_disparity": "capture.sgbm",
    "match_photograph": "capture.photo",
    "PhotoOptions": "capture.photo",
    "stereo_rectify": "capture.rectify",
    "Rectification": "capture.rectify",
    "read_pfm": "capture.pfm",
    "write_pfm": "capture.pfm",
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
