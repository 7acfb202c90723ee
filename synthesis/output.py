"""Writing a synthesised utterance as a mesh sequence.

The output is the shared mesh-sequence format (``lipcap.meshseq``) with one
sentence, its phones, and the extras

``extras/state_path.npy``  int32 [N]        the state of every frame
``extras/y.npy``           float32 [N, dY]  the synthesised trajectory in Y

and in ``meta.json`` a ``synthesis`` entry holding the method, the model,
the targets (frames, states, phones), the path's ``log_probability`` (also
at the top level) and any targets that were out of reach.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.meshseq import MeshSequenceWriter

__all__ = ["write_result"]


def write_result(path, result, space, *, phones, targets, sentence_id="synth", text="", source="", model_path=""):
    """Write one :class:`~synthesis.synth.SynthResult` as a mesh sequence folder (atomically)."""
    n = result.vertices.shape[0]
    states = result.states if result.states is not None else np.full(n, -1, np.int32)
    lp = result.log_probability
    meta = {
        "log_probability": None if not np.isfinite(lp) else float(lp),
        "synthesis": {
            "method": result.method,
            "model": str(model_path),
            "input": source,
            "log_probability": None if not np.isfinite(lp) else float(lp),
            "target_frames": [int(f) for f in targets.frames],
            "target_states": [int(s) for s in targets.states],
            "target_phones": list(targets.labels),
            "fallbacks": result.fallbacks,
            "frame": "the model's stabilised face frame",
        },
    }
    with MeshSequenceWriter(Path(path), space.faces, space.groups, fps=space.fps, meta=meta) as w:
        w.begin_sentence(sentence_id, text=text, phones=phones)
        w.append(result.vertices, state_path=states.astype(np.int32), y=result.y.astype(np.float32))
    return Path(path)
