"""lipcap: from 60 Hz multi-camera face capture to synthesised 3D lip motion.

The ``lipcap`` package holds what the stages share: the command line, the
file formats handed between stages (mesh sequences, phone labels, the rig
calibration), atomic writes, the parallel executor and the end-to-end
pipeline. Each stage lives in its own top-level package (``capture``,
``registration``, ``manifold``, ``synthesis``, ``viewer``, ``sample_rigs``).
The names other than the errors are imported on first use (PEP 562), so that
``import lipcap`` does not load NumPy::

    from lipcap import LipcapError, MeshSequence, read_rig, read_labels
"""

from __future__ import annotations

import importlib

from lipcap.errors import LipcapError, UsageError

_EXPORTS = {
    "MeshSequence": "lipcap.meshseq",
    "MeshSequenceWriter": "lipcap.meshseq",
    "Sentence": "lipcap.meshseq",
    "write_mesh_sequence": "lipcap.meshseq",
    "Rig": "lipcap.rigfile",
    "Camera": "lipcap.rigfile",
    "read_rig": "lipcap.rigfile",
    "write_rig": "lipcap.rigfile",
    "Phone": "lipcap.phones",
    "read_labels": "lipcap.phones",
    "run_demo": "lipcap.pipeline",
}

__all__ = sorted(["LipcapError", "UsageError", "__version__", *_EXPORTS])
__version__ = "0.1.0"


def __getattr__(name):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'lipcap' has no attribute {name!r}") from None
    return getattr(importlib.import_module(module), name)


def __dir__():
    return __all__
