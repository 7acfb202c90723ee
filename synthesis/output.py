"""Writing a synthesised utterance as a mesh sequence.

The output is the shared mesh-sequence format (``lipcap.meshseq``) with one
sentence, its phones, and the extras

``extras/state_path.npy``  int32 [N]        the state of every frame
``extras/y.npy``           float32 [N, dY]  the synthesised trajectory in Y

and in ``meta.json`` a ``synthesis`` entry holding the method, the model,
the targets (frames, states, phones), the path's ``log_probability`` (also
at the top level), any targets that were out of reach and the synthesis
``options`` (:class:`synthesis.options.SynthOptions`).

With sound (``lipcap synth --speak`` or ``--audio``), the folder holds
``audio.wav`` too, and ``meta.json`` an ``audio`` entry:
``{"file": "audio.wav", "offset_s": t, "sample_rate": Hz, "duration_s": s,
"source": ...}``, where ``t`` is the sequence time (seconds from its first
frame) at which the sound's first sample plays; for ``--speak`` also
``"phonemes"``, espeak-ng's events as ``[mnemonic, ms into the sound]``
(espeak-ng's timing varies by a few milliseconds from run to run, so these
are the ones the labels came from). ``lipcap view --save`` puts the sound
in the video.

The meshes are written a block at a time (:meth:`Synthesiser.iter_meshes`),
so a long utterance is never held in memory as meshes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lipcap.meshseq import MeshSequenceWriter

__all__ = ["write_result", "AUDIO_FILE"]

#: The name of a sequence's sound in its folder.
AUDIO_FILE = "audio.wav"


def write_result(path, result, space, *, phones, targets, sentence_id="synth", text="", source="", model_path="",
                 blocks=None, overwrite: bool = False, audio=None, options=None):
    """Write one :class:`~synthesis.synth.SynthResult` as a mesh sequence folder (atomically).

    Parameters
    ----------
    path : path-like
    result : SynthResult
        With its meshes (``vertices``), or without them and ``blocks``.
    space : SynthesisSpace
    phones : list of Phone
    targets : Targets
    blocks : iterable of ndarray [b, V, 3], optional
        The meshes of consecutive frames, block by block
        (``Synthesiser.iter_meshes(result)``), in place of ``result.vertices``.
    overwrite : bool
        As for :class:`~lipcap.meshseq.MeshSequenceWriter`.
    audio : dict, optional
        The utterance's sound: ``{"path": a WAV file, "offset_s": float,
        "sample_rate": int, "duration_s": float, "source": str}``; the file is
        copied into the folder as ``audio.wav`` and the rest recorded in
        ``meta.json["audio"]``.
    options : SynthOptions, optional
        The synthesis options, recorded as ``meta.json["synthesis"]["options"]``
        (``SynthOptions.from_dict`` reads them back).

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        If the blocks do not cover the result's frames.
    """
    n = result.fx.shape[0] if result.vertices is None else result.vertices.shape[0]
    if blocks is None:
        if result.vertices is None:
            raise ValueError("write_result: a result without meshes needs blocks (Synthesiser.iter_meshes)")
        blocks = [result.vertices]
    states = (result.states if result.states is not None else np.full(n, -1, np.int32)).astype(np.int32)
    y = result.y.astype(np.float32)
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
    if options is not None:
        meta["synthesis"]["options"] = options.to_dict()
    if audio is not None:
        meta["audio"] = {"file": AUDIO_FILE, **{k: v for k, v in audio.items() if k != "path"}}
    with MeshSequenceWriter(Path(path), space.faces, space.groups, fps=space.fps, meta=meta, overwrite=overwrite) as w:
        if audio is not None:
            w.attach(AUDIO_FILE, audio["path"])
        w.begin_sentence(sentence_id, text=text, phones=phones)
        a = 0
        for block in blocks:
            b = a + block.shape[0]
            if b > n:
                raise ValueError(f"write_result: mesh blocks run past the result's {n} frames")
            w.append(block, state_path=states[a:b], y=y[a:b])
            a = b
        if a != n:
            raise ValueError(f"write_result: mesh blocks cover {a} of the result's {n} frames")
    return Path(path)
