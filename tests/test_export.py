"""``lipcap export``: every format read back by an independent reader, frame by frame within 0.01 mm."""

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from fuzzing import examples  # noqa: E402

from lipcap import LipcapError
from lipcap.atomic import FILES
from lipcap.cli import main
from lipcap.cli_export import export_sequence
from lipcap.export import from_units, pca_morph_basis, to_units, write_glb
from lipcap.meshseq import MeshSequence, Sentence, write_mesh_sequence
from lipcap.phones import Phone

ROOT = Path(__file__).resolve().parents[1]
TOL_MM = 0.01
FPS = 60.0
GROUPS = {"lips": [0, 1], "inner_lips": [1], "upper_face": [2, 3]}
PHONES_S1 = [Phone(0.0, 0.1, "h#"), Phone(0.1, 0.3, "m"), Phone(0.3, 0.6, "ah")]
PHONES_S2 = [Phone(0.0, 0.15, "pau"), Phone(0.15, 0.4, "b")]


def _grid(rows=15, cols=20):
    """A curved face-sized patch (mm) and its triangles: rows * cols vertices."""
    u, v = np.meshgrid(np.linspace(-45, 45, cols), np.linspace(-35, 35, rows))
    base = np.stack([u.ravel(), v.ravel(), 25 * np.exp(-(u.ravel() ** 2 + v.ravel() ** 2) / 900)], 1)
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    return base, np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)]).astype(np.int32)


def _smooth_motion(n=60, seed=0, noise=0.0):
    """Random smooth motion: a few spatially smooth modes with smooth random weights (mm)."""
    rng = np.random.default_rng(seed)
    base, faces = _grid()
    t = np.arange(n) / FPS
    modes = np.stack([np.sin(base[:, :1] / rng.uniform(8, 30) + rng.uniform(0, 6, size=(1, 3))) for _ in range(5)])
    w = np.stack([3 * np.sin(2 * np.pi * rng.uniform(0.5, 3) * t + rng.uniform(0, 6)) for _ in range(5)], 1)
    frames = base[None] + np.einsum("nk,kvc->nvc", w, modes) + rng.normal(scale=noise, size=(n,) + base.shape)
    return frames.astype(np.float32), faces


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory):
    frames, faces = _smooth_motion()
    path = tmp_path_factory.mktemp("export") / "talker"
    sentences = [Sentence("s1", 0, 36, "mum", PHONES_S1), Sentence("s2", 36, 24, "bob", PHONES_S2)]
    return write_mesh_sequence(path, frames, faces, GROUPS, fps=FPS, sentences=sentences)


def _truth(seq_path):
    seq = MeshSequence(seq_path)
    return np.asarray(seq.vertices, dtype=np.float64), np.asarray(seq.faces)


def _worst_mm(points, truth, units, up):
    return float(np.linalg.norm(from_units(points, units, up) - truth, axis=-1).max())


def _run(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


# -- units and axes ------------------------------------------------------------------------------

def test_to_units_matches_hand_computed_values():
    p = np.array([[10.0, 20.0, 30.0], [-1.0, 0.0, 2.5]])
    np.testing.assert_allclose(to_units(p, "m", "y"), [[0.01, 0.02, 0.03], [-0.001, 0.0, 0.0025]])
    np.testing.assert_allclose(to_units(p, "cm", "y"), [[1.0, 2.0, 3.0], [-0.1, 0.0, 0.25]])
    # z up: the face frame's y (up) becomes z, its z (out of the face) becomes -y
    np.testing.assert_allclose(to_units(p, "cm", "z"), [[1.0, -3.0, 2.0], [-0.1, -0.25, 0.0]])
    np.testing.assert_allclose(to_units(p, "mm", "z"), [[10.0, -30.0, 20.0], [-1.0, -2.5, 0.0]])
    np.testing.assert_allclose(from_units(to_units(p, "m", "z"), "m", "z"), p)


def test_z_up_is_a_rotation_not_a_mirror():
    ex, ey, ez = to_units(np.eye(3), "mm", "z")
    np.testing.assert_allclose(np.cross(ex, ey), ez)  # a right-handed frame stays right-handed


# -- OBJ ---------------------------------------------------------------------------------------

def test_obj_sequence_read_back_by_trimesh_matches_every_frame(seq_path, tmp_path):
    import trimesh

    truth, faces = _truth(seq_path)
    out = tmp_path / "talker_obj"
    s = export_sequence(seq_path, out, fmt="obj", units="cm", up="z")
    objs = sorted(out.glob("*.obj"))
    assert len(objs) == len(truth) == s["frames"]
    for i, f in enumerate(objs):
        mesh = trimesh.load(f, process=False, maintain_order=True)
        np.testing.assert_array_equal(mesh.faces, faces)
        assert _worst_mm(mesh.vertices, truth[i], "cm", "z") <= TOL_MM, f.name
    assert json.loads((out / "phones.json").read_text())["n_frames"] == len(truth)


def test_obj_folder_holding_a_users_file_is_refused_and_kept(seq_path, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(LipcapError, match=r"mine.*notes\.txt.*--overwrite"):
        export_sequence(seq_path, out, fmt="obj")
    assert (out / "notes.txt").read_text() == "keep me"
    assert not list(out.glob("*.obj"))
    # a second export over lipcap's own folder is allowed
    export_sequence(seq_path, tmp_path / "obj", fmt="obj")
    export_sequence(seq_path, tmp_path / "obj", fmt="obj", units="mm")
    assert len(list((tmp_path / "obj").glob("*.obj"))) == 60


# -- PC2 ---------------------------------------------------------------------------------------

def _read_pc2(path):
    """An independent PC2 reader: a numpy structured header, then float32 samples."""
    raw = Path(path).read_bytes()
    head = np.frombuffer(raw, dtype=np.dtype([("magic", "S12"), ("version", "<i4"), ("points", "<i4"),
                                              ("start", "<f4"), ("rate", "<f4"), ("samples", "<i4")]), count=1)[0]
    data = np.frombuffer(raw, dtype="<f4", offset=32)
    return head, data.reshape(int(head["samples"]), int(head["points"]), 3)


def test_pc2_header_and_every_frame_match(seq_path, tmp_path):
    import trimesh

    truth, faces = _truth(seq_path)
    out = tmp_path / "talker.pc2"
    s = export_sequence(seq_path, out)
    assert (s["units"], s["up"]) == ("m", "z")  # Blender's Mesh Cache and 3ds Max read it unconverted
    head, frames = _read_pc2(out)
    assert head["magic"] == b"POINTCACHE2"  # numpy strips the trailing NUL of the 12 bytes
    assert out.read_bytes()[:12] == b"POINTCACHE2\0"
    assert (head["version"], head["points"], head["samples"]) == (1, truth.shape[1], len(truth))
    assert (head["start"], head["rate"]) == (0.0, 1.0)
    assert out.stat().st_size == 32 + truth.size * 4
    for i in range(len(truth)):
        assert _worst_mm(frames[i], truth[i], "m", "z") <= TOL_MM, i
    mesh = trimesh.load(tmp_path / "talker.obj", process=False, maintain_order=True)  # the mesh the cache drives
    np.testing.assert_array_equal(mesh.faces, faces)
    assert _worst_mm(mesh.vertices, truth[0], "m", "z") <= TOL_MM


# -- glTF ------------------------------------------------------------------------------------

def _gltf_frames(path):
    """Rebuild every keyed frame of a .glb with pygltflib: base + weights @ targets."""
    import pygltflib

    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()

    def data(i, width):
        acc = g.accessors[i]
        view = g.bufferViews[acc.bufferView]
        dtype = {5126: "<f4", 5123: "<u2", 5125: "<u4"}[acc.componentType]
        off = (view.byteOffset or 0) + (acc.byteOffset or 0)
        return np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=off).reshape(acc.count, width)

    prim = g.meshes[0].primitives[0]
    base = data(prim.attributes.POSITION, 3).astype(np.float64)
    targets = np.stack([data(t["POSITION"] if isinstance(t, dict) else t.POSITION, 3) for t in prim.targets])
    sampler = g.animations[0].samplers[0]
    times = data(sampler.input, 1).ravel()
    weights = data(sampler.output, 1).reshape(len(times), len(targets)).astype(np.float64)
    frames = base[None] + np.einsum("nk,kvc->nvc", weights, targets.astype(np.float64))
    return g, times, frames, data(prim.indices, 1).reshape(-1, 3), base


def test_glb_rebuilt_by_pygltflib_matches_every_frame(seq_path, tmp_path):
    truth, faces = _truth(seq_path)
    s = export_sequence(seq_path, tmp_path / "talker.glb")
    g, times, frames, indices, base = _gltf_frames(tmp_path / "talker.glb")
    assert g.asset.version == "2.0" and g.animations[0].channels[0].target.path == "weights"
    np.testing.assert_array_equal(indices, faces)
    np.testing.assert_allclose(times, np.arange(len(truth)) / FPS, rtol=1e-6)
    worst = max(_worst_mm(frames[i], truth[i], "m", "y") for i in range(len(truth)))
    assert worst <= TOL_MM
    assert s["max_error_mm"] == pytest.approx(worst, abs=1e-5)
    # compact: five smooth modes need a handful of targets, not one per frame
    assert 1 <= s["morph_targets"] == len(g.meshes[0].primitives[0].targets) <= 10
    np.testing.assert_allclose(base, truth.mean(axis=0) / 1000, atol=1e-8)  # the base mesh is the mean shape


def test_glb_per_frame_targets_match_every_frame(seq_path, tmp_path):
    truth, _ = _truth(seq_path)
    s = export_sequence(seq_path, tmp_path / "frames.glb", morph="frames")
    g, _, frames, _, _ = _gltf_frames(tmp_path / "frames.glb")
    assert s["morph_targets"] == len(truth) and g.animations[0].samplers[0].interpolation == "STEP"
    assert max(_worst_mm(frames[i], truth[i], "m", "y") for i in range(len(truth))) <= TOL_MM


def _gltf_validator():
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the Khronos glTF validator cannot run (make test installs it where npm exists)")
    dirs = [Path(sys.prefix) / "node" / "node_modules", ROOT / ".venv" / "node" / "node_modules"]
    dirs += [Path(p) for p in os.environ.get("NODE_PATH", "").split(os.pathsep) if p]
    for d in dirs:
        if (d / "gltf-validator").is_dir():
            return node, d
    pytest.skip("npm package gltf-validator not found in .venv/node/node_modules or NODE_PATH (make bootstrap installs it)")


VALIDATE_JS = """
const validator = require('gltf-validator');
const buf = require('fs').readFileSync(process.argv[1]);
validator.validateBytes(new Uint8Array(buf)).then(r => console.log(JSON.stringify(r.issues)),
                                                  e => { console.error(String(e)); process.exit(3); });
"""


@pytest.mark.parametrize("morph", ["pca", "frames"])
def test_glb_passes_khronos_validator_with_zero_errors(seq_path, tmp_path, morph):
    node, modules = _gltf_validator()
    out = tmp_path / f"{morph}.glb"
    export_sequence(seq_path, out, morph=morph)
    r = subprocess.run([node, "-e", VALIDATE_JS, str(out)], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "NODE_PATH": str(modules)})
    assert r.returncode == 0, r.stderr
    issues = json.loads(r.stdout)
    assert issues["numErrors"] == 0, issues["messages"][:5]
    assert issues["numWarnings"] == 0, issues["messages"][:5]


def test_glb_refuses_key_times_that_do_not_increase(tmp_path):
    frames, faces = _smooth_motion(n=4)
    with pytest.raises(LipcapError, match="key times would not increase"):
        write_glb(tmp_path / "x.glb", pca_morph_basis(frames), faces, fps=1e300)  # key times 1e-300 s round to float32 zero
    assert not list(tmp_path.iterdir())


def test_glb_refuses_other_units_or_up_axis(seq_path, tmp_path):
    with pytest.raises(LipcapError, match="glTF 2.0 is metres with y up"):
        export_sequence(seq_path, tmp_path / "x.glb", units="cm")
    with pytest.raises(LipcapError, match="glTF 2.0 is metres with y up"):
        export_sequence(seq_path, tmp_path / "x.glb", up="z")
    assert not list(tmp_path.iterdir())


def test_pca_basis_reaches_the_tolerance_with_noisy_frames():
    frames, _ = _smooth_motion(n=40, noise=0.05)
    basis = pca_morph_basis(frames, "m", "y")
    rebuilt = basis.frames()
    assert _worst_mm(rebuilt, frames.astype(np.float64), "m", "y") <= TOL_MM
    assert basis.targets.shape[0] > 5  # the noise needs more than the five modes
    assert np.abs(basis.weights).max() <= 1.0  # within shape-key slider range
    with pytest.raises(LipcapError, match=r"4 morph targets .* raise max_targets, or raise tol_mm"):
        pca_morph_basis(frames, "m", "y", max_targets=4)


@settings(max_examples=examples(25), deadline=None)
@given(n=st.integers(1, 12), v=st.integers(1, 9), rank=st.integers(0, 4), scale=st.floats(1e-3, 1e3),
       seed=st.integers(0, 2**32 - 1), up=st.sampled_from(["y", "z"]))
def test_pca_basis_rebuilds_any_sequence_within_tolerance(n, v, rank, scale, seed, up):
    rng = np.random.default_rng(seed)
    frames = rng.normal(size=(1, v, 3)) * 50 + scale * np.einsum("nk,kvc->nvc", rng.normal(size=(n, rank)),
                                                                  rng.normal(size=(rank, v, 3)))
    frames = frames.astype(np.float32)
    basis = pca_morph_basis(frames, "m", up)
    assert basis.targets.shape[0] <= min(rank, n)
    assert _worst_mm(basis.frames(), frames.astype(np.float64), "m", up) <= TOL_MM


# -- USD ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("suffix, units, up, metres", [(".usda", "cm", "y", 0.01), (".usdc", "mm", "z", 0.001)])
def test_usd_read_back_by_usd_core_matches_every_frame(seq_path, tmp_path, suffix, units, up, metres):
    from pxr import Usd, UsdGeom

    truth, faces = _truth(seq_path)
    out = tmp_path / f"talker{suffix}"
    export_sequence(seq_path, out, units=units, up=up, fps=30)
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(metres)
    assert UsdGeom.GetStageUpAxis(stage) == (UsdGeom.Tokens.y if up == "y" else UsdGeom.Tokens.z)
    assert stage.GetTimeCodesPerSecond() == 30 and stage.GetEndTimeCode() == len(truth) - 1
    mesh = next(UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    np.testing.assert_array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), faces)
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    assert mesh.GetPointsAttr().GetNumTimeSamples() == len(truth)
    for i in range(len(truth)):
        pts = np.asarray(mesh.GetPointsAttr().Get(Usd.TimeCode(i)), dtype=np.float64)
        assert _worst_mm(pts, truth[i], units, up) <= TOL_MM, i


# -- phones side-car and command line ------------------------------------------------------------

def test_phones_sidecar_has_absolute_times_in_seconds_and_frames(seq_path, tmp_path):
    export_sequence(seq_path, tmp_path / "a.glb")
    side = json.loads((tmp_path / "a.glb.phones.json").read_text())
    s1, s2 = side["sentences"]
    assert (s2["id"], s2["start_frame"], s2["start"]) == ("s2", 36, pytest.approx(0.6))
    # s2's "b" runs 0.15-0.4 s from its sentence start, which is frame 36 = 0.6 s
    b = s2["phones"][1]
    assert b["label"] == "b"
    assert (b["start"], b["end"]) == (pytest.approx(0.75, abs=1e-4), pytest.approx(1.0, abs=1e-4))
    assert (b["start_frame"], b["end_frame"]) == (pytest.approx(45, abs=1e-2), pytest.approx(60, abs=1e-2))
    assert [p["label"] for p in s1["phones"]] == ["h#", "m", "ah"]
    # at --fps 30 the frames stay and the seconds double
    export_sequence(seq_path, tmp_path / "b.glb", fps=30)
    b30 = json.loads((tmp_path / "b.glb.phones.json").read_text())["sentences"][1]["phones"][1]
    assert b30["start_frame"] == pytest.approx(45, abs=1e-2) and b30["start"] == pytest.approx(1.5, abs=1e-3)


def test_existing_output_file_is_kept_unless_overwrite(seq_path, tmp_path, capsys):
    out = tmp_path / "talker.glb"
    out.write_bytes(b"a user's file")
    rc, _, err = _run(["export", str(seq_path), "-o", str(out)], capsys)
    assert rc == 1 and "talker.glb: exists and lipcap did not write it" in err and "--overwrite" in err and err.count("\n") == 1
    assert out.read_bytes() == b"a user's file"
    assert not (tmp_path / "talker.glb.phones.json").exists()
    rc, _, _ = _run(["export", str(seq_path), "-o", str(out), "--overwrite", "-q"], capsys)
    assert rc == 0 and out.read_bytes()[:4] == b"glTF"


def test_json_summary_counts_frames_files_and_bytes(seq_path, tmp_path, capsys):
    rc, out, _ = _run(["export", str(seq_path), "-o", str(tmp_path / "t.pc2"), "--json"], capsys)
    s = json.loads(out)
    assert rc == 0 and (s["frames"], s["vertices"], s["format"]) == (60, 300, "pc2")
    assert sorted(Path(f).name for f in s["files"]) == ["t.obj", "t.pc2", "t.pc2.phones.json"]
    assert s["bytes"] == sum(p.stat().st_size for p in tmp_path.iterdir() if p.name != FILES)
    assert s["max_error_mm"] <= TOL_MM


@pytest.mark.parametrize("argv, message", [
    (["export", "{tmp}/nothing", "-o", "{tmp}/x.glb"], "nothing: no mesh sequence here"),
    (["export", "{seq}", "-o", "{tmp}/x.fbx"], "cannot tell the format"),
    (["export", "{seq}", "-o", "{tmp}/x.gltf", "--format", "gltf"], "is named .glb"),
    (["export", "{seq}", "-o", "{tmp}/x.obj", "--format", "obj"], "a folder of OBJ files"),
    (["export", "{seq}", "-o", "{seq}/inside.glb"], "inside the sequence folder"),
])
def test_command_line_errors_are_one_line(seq_path, tmp_path, capsys, argv, message):
    before = sorted(p.name for p in seq_path.iterdir())
    argv = [a.format(tmp=tmp_path, seq=seq_path) for a in argv]
    rc, _, err = _run(argv, capsys)
    assert rc == 1 and message in err and err.count("\n") == 1 and "Traceback" not in err
    assert sorted(p.name for p in seq_path.iterdir()) == before


def test_nan_frame_is_named(tmp_path):
    frames, faces = _smooth_motion(n=5)
    frames[3, 7, 1] = np.nan
    # the writer refuses NaN, so a damaged file is made by hand
    seq = write_mesh_sequence(tmp_path / "s", np.zeros_like(frames), faces, GROUPS)
    arr = np.load(seq / "vertices.npy")
    arr[:] = frames
    np.save(seq / "vertices.npy", arr)
    with pytest.raises(LipcapError, match=r"vertices.npy: frame 3 holds NaN"):
        export_sequence(seq, tmp_path / "x.glb")


def test_help_lists_the_formats(capsys):
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    out = capsys.readouterr().out
    assert all(f in out for f in ("obj", "pc2", "gltf", "usd", "--units", "--up", "--fps", "--json"))


# -- the sequence files export reads: any damage gives a result or a LipcapError ----------------

SEQ_FILES = ["meta.json", "sentences.json", "faces.npy", "vertices.npy", "frame_time.npy",
             "frame_sentence.npy", "phones/s1.phn"]


@pytest.fixture(scope="module")
def small_seq(tmp_path_factory):
    frames, faces = _smooth_motion(n=8)
    path = tmp_path_factory.mktemp("fuzz") / "seq"
    return write_mesh_sequence(path, frames, faces, GROUPS, sentences=[Sentence("s1", 0, 8, "mum", PHONES_S1)])


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(SEQ_FILES), cut=st.floats(0, 1), junk=st.binary(max_size=24),
       how=st.sampled_from(["truncate", "overwrite", "replace"]), fmt=st.sampled_from(["x.glb", "x.pc2", "x.usda"]))
def test_damaged_sequence_gives_result_or_lipcap_error(small_seq, name, cut, junk, how, fmt):
    with tempfile.TemporaryDirectory() as d:
        seq = Path(d) / "seq"
        shutil.copytree(small_seq, seq)
        p = seq / name
        raw = p.read_bytes()
        at = int(cut * len(raw))
        p.write_bytes({"truncate": raw[:at], "overwrite": raw[:at] + junk + raw[at + len(junk):],
                       "replace": junk}[how])
        try:
            s = export_sequence(seq, Path(d) / fmt)
        except LipcapError as e:
            assert "\n" not in str(e)
        else:  # damaged coordinates may be far from the origin, where float32 itself is coarser than 0.01 mm
            assert s["frames"] == 8 and np.isfinite(s["max_error_mm"]) and Path(s["output"]).is_file()


@pytest.mark.parametrize("fps, message", [("0.0001", "--fps 0.0001 is not a frame rate"), ("1e9", "--fps 1000000000.0 is not")])
def test_frame_rate_out_of_range_is_refused(seq_path, tmp_path, capsys, fps, message):
    rc, _, err = _run(["export", str(seq_path), "-o", str(tmp_path / "x.glb"), "--fps", fps], capsys)
    assert rc == 2 and message in err and not list(tmp_path.iterdir())


def test_frame_rate_from_meta_out_of_range_names_meta(tmp_path):
    frames, faces = _smooth_motion(n=4)
    seq = write_mesh_sequence(tmp_path / "s", frames, faces, GROUPS, fps=1e-9)
    with pytest.raises(LipcapError, match=r"meta.json: fps 1e-09 is not a frame rate.*give --fps"):
        export_sequence(seq, tmp_path / "x.glb")
    assert export_sequence(seq, tmp_path / "x.glb", fps=25)["fps"] == 25


def _npy_header_damage(raw):
    at = raw.index(b"\n") - 1  # the header's last padding space becomes an unclosed bracket, which numpy tokenises
    return raw[:at] + b"(" + raw[at + 1:]


@pytest.mark.parametrize("name, damage", [
    ("meta.json", lambda raw: b"1"),
    ("meta.json", lambda raw: b"[]"),
    ("meta.json", lambda raw: raw.replace(b'"fps": 60.0', b'"fps": "fast"')),
    ("meta.json", lambda raw: raw.replace(b'"fps": 60.0', b'"fps": null')),
    ("vertices.npy", _npy_header_damage),
    ("frame_sentence.npy", _npy_header_damage),
], ids=["meta-int", "meta-list", "fps-text", "fps-null", "vertices-header", "frame-sentence-header"])
def test_damaged_sequence_file_is_a_one_line_error_naming_the_sequence(small_seq, tmp_path, name, damage):
    seq = tmp_path / "seq"
    shutil.copytree(small_seq, seq)
    raw = (seq / name).read_bytes()
    (seq / name).write_bytes(damage(raw))
    assert (seq / name).read_bytes() != raw
    with pytest.raises(LipcapError, match=str(seq)) as e:
        export_sequence(seq, tmp_path / "x.glb")
    assert "\n" not in str(e.value)
    assert not (tmp_path / "x.glb").exists()


def test_a_rerun_replaces_lipcaps_own_export_but_not_an_edited_one(seq_path, tmp_path, capsys):
    out = tmp_path / "t.glb"
    assert _run(["export", str(seq_path), "-o", str(out), "-q"], capsys)[0] == 0
    assert _run(["export", str(seq_path), "-o", str(out), "-q"], capsys)[0] == 0  # lipcap's own: replaced
    out.write_bytes(out.read_bytes()[:-4] + b"edit")
    rc, _, err = _run(["export", str(seq_path), "-o", str(out), "-q"], capsys)
    assert rc == 1 and "t.glb" in err and out.read_bytes().endswith(b"edit")
