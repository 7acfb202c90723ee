"""Property tests: whatever a take's ``surfaces/`` holds, reconstruct replaces a file only when a frame's ``.json`` proves it lipcap's."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from hypothesis import HealthCheck, given, settings, strategies as st

from capture.reconstruct import QUALITY_FORMAT, _refuse_unproven
from fuzzing import examples
from lipcap.errors import LipcapError
from lipcap.resume import file_key

FUZZ = settings(max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

_JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=5),
                     lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
                     max_leaves=12)



class _Rig:
    pairs: list = []  # depth maps not asked for: no camera setup needed


def _frame_record(kind, ply_key, junk):
    """A frame's .json: lipcap's own (true or stale key), or anything else."""
    if kind == "true":
        return json.dumps({"outputs": {"surfaces/000000.ply": [ply_key]}})
    if kind == "stale":
        return json.dumps({"outputs": {"surfaces/000000.ply": [[ply_key[0] + 1, ply_key[1]], [ply_key[0], ply_key[1] - 1]]}})
    if kind == "previous":
        return json.dumps({"outputs": {"surfaces/000000.ply": [[1, 2], ply_key]}})
    return json.dumps(junk)


@FUZZ
@given(ply=st.booleans(), kind=st.sampled_from(["true", "stale", "previous", "junk", "bytes", "none"]), junk=_JSON,
       raw=st.binary(max_size=24), quality=st.sampled_from(["none", "own", "junk", "bytes"]), qjunk=_JSON)
def test_any_surfaces_folder_is_proven_or_refused_in_one_line(tmp_path_factory, ply, kind, junk, raw, quality, qjunk):
    take = tmp_path_factory.mktemp("take")
    out = take / "surfaces"
    out.mkdir()
    p = out / "000000.ply"
    if ply:
        p.write_bytes(b"ply\nsomeone's mesh\n")
    key = file_key(p) if ply else [0, 0]
    js = out / "000000.json"
    if kind == "bytes":
        js.write_bytes(raw)
    elif kind != "none":
        js.write_text(_frame_record(kind, key, junk))
    q = out / "quality.json"
    if quality == "own":
        q.write_text(json.dumps({"format": QUALITY_FORMAT, "frames": qjunk}))
    elif quality == "junk":
        q.write_text(json.dumps(qjunk))
    elif quality == "bytes":
        q.write_bytes(raw)
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    try:
        _refuse_unproven(take, out, [0], _Rig(), volume_mm=None, depth=None)
    except LipcapError as e:
        msg = str(e)
        assert "\n" not in msg and "move it away" in msg
        assert msg.startswith(f"{q}:") or msg.startswith(f"{p}:")
    else:
        # accepted: nothing there, or exactly what lipcap's records prove
        assert not ply or kind in ("true", "previous")
        own_quality = isinstance(qjunk, dict) and qjunk.get("format") == QUALITY_FORMAT
        assert quality in ("none", "own") or (quality == "junk" and own_quality)
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before  # checking never changes a file
    shutil.rmtree(take)
