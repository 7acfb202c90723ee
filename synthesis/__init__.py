"""Synthesis: Markov paths on the manifold's states and the inverse map to meshes.

The public names below are imported on first use (PEP 562), so that
``import synthesis`` stays cheap and ``lipcap --help`` fast::

    from synthesis import load_space, Synthesiser, PhoneTargetModel, read_utterance, write_result
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "load_space": "synthesis.space",
    "from_manifold": "synthesis.space",
    "SynthesisSpace": "synthesis.space",
    "Synthesiser": "synthesis.synth",
    "SynthResult": "synthesis.synth",
    "Targets": "synthesis.synth",
    "PhoneTargetModel": "synthesis.targets",
    "read_utterance": "synthesis.inputs",
    "write_result": "synthesis.output",
    "evaluate_heldout": "synthesis.evaluate",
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
