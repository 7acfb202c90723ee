"""``lipcap template --frame N``: the base face wrapped onto a rendered take, judged against its truth.

One small take (640 x 512, three frames, a subject other than the base face)
is rendered and reconstructed once per module; the template is wrapped from
frame 0 with the take's ``truth/`` moved away, so the stage cannot read it.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzzing import examples
from capture.options import ReconstructOptions
from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence, write_mesh_sequence
from registration.bench import registration_errors, template_errors
from registration.layout import read_template
from registration.take import register_take, rigid_fit
from registration.dense import vertex_normals
from registration.wrap import REQUIRED_GROUPS, default_base, lip_gap_mm, read_base_mesh
from sample_rigs.face import build_face


@pytest.fixture(scope="module")
def wrapped(tmp_path_factory):
    root = tmp_path_factory.mktemp("wrap")
    take = root / "take"
    # the clean renders the wrap's floors were measured on (with the IR realism effects on, the
    # surface and so the template are a little worse: 0.32 mm where 0.28 mm; docs/registration.md)
    assert main(["rig", "render", "--seconds", "0.05", "--width", "640", "--height", "512", "--seed", "5",
                 "--no-realism", "--jobs", "2", "--out", str(take)]) == 0
    shutil.copy2(take / "truth" / "rig.yaml", take / "rig.yaml")  # the take's calibration: here the true one
    assert main(["reconstruct", str(take), "--jobs", "2"]) == 0
    away = root / "truth-away"
    (take / "truth").rename(away)  # lipcap template must not need (or open) the truth
    try:
        rc = main(["template", str(take), "--frame", "0", "-o", str(root / "template")])
        truth_absent = not (take / "truth").exists()
    finally:
        away.rename(take / "truth")
    return {"root": root, "take": take, "template": root / "template", "rc": rc, "truth_absent": truth_absent}


def test_template_is_written_without_the_takes_truth(wrapped):
    assert wrapped["truth_absent"] and wrapped["rc"] == 0
    t = read_template(wrapped["template"])
    assert len(t.vertices) == MeshSequence(wrapped["take"] / "truth" / "mesh").n_vertices


def test_template_matches_the_subjects_true_face_where_the_ir_cameras_see_it(wrapped):
    take = wrapped["take"]
    e = template_errors(wrapped["template"], take, 0)
    # the base face posed as well as rigidly possible on the truth: what wrapping has to improve on
    truth = MeshSequence(take / "truth" / "mesh")
    V = np.asarray(truth.vertices[0], np.float64)
    base = read_base_mesh()
    R, t = rigid_fit(base.vertices, V)
    posed = base.vertices @ R.T + t
    from registration.bench import seen_skin
    from lipcap.rigfile import read_rig

    seen = seen_skin(V, truth.faces, truth.groups, read_rig(take / "rig.yaml"))
    rigid_rms = float(np.sqrt(np.mean(np.sum((posed[seen] - V[seen]) ** 2, 1))))
    assert e["template_rms_mm"] < 0.45 * rigid_rms, (e, rigid_rms)  # measured 0.20 against 0.79 mm
    # measured 0.20 mm where the IR cameras see the skin (the floor: 0.3), 0.58 mm at the
    # 99th percentile of all skin (0.26 and 0.88 mm without the lip modes)
    assert e["template_rms_mm"] < 0.3, e
    assert e["template_p99_mm"] < 0.9, e
    # the lips' posture fitted by the base's modes: measured 0.32 mm (0.56 with the base's own lips)
    assert e["template_lip_rms_mm"] < 0.45, e


def test_every_detected_marker_is_placed_near_its_true_position(wrapped):
    e = template_errors(wrapped["template"], wrapped["take"], 0)
    t = read_template(wrapped["template"])
    assert e["template_markers_placed"] == len(t.points)  # none placed more than 2 mm from a true marker
    # measured 35 of 36 (the faint dots detected, those both colour cameras see triangulated); 30 before
    assert e["template_markers_placed"] >= 0.9 * e["template_markers_visible"], e
    assert e["template_marker_median_mm"] < 0.5, e
    assert e["template_contour_median_mm"] < 0.5, e  # measured 0.13 mm
    assert len(t.contour) >= 20  # 3 mm apart along the outline the colour cameras see (measured 28)


def test_template_records_its_take_frame_base_options_and_input_keys(wrapped):
    rec = json.loads((wrapped["template"] / "template.json").read_text())
    assert rec["frame"] == 0 and rec["take"] == str(wrapped["take"])
    assert rec["base"] == str(default_base())
    assert set(rec["inputs"]) >= {"surface", "rig", "base", "base_sidecar", "base_modes", "images"}
    assert rec["inputs"]["surface"] and rec["options"]["min_markers"] == 12
    assert rec["options"]["lip_modes"] is True and set(rec["fit"]["lip_modes"]) == set(read_base_mesh().mode_names)


def test_registration_from_the_wrapped_template_follows_the_true_mesh(wrapped, tmp_path):
    take = wrapped["take"]
    s = register_take(take, wrapped["template"], out=tmp_path / "registered", jobs=1, progress=False, frames="1:3")
    e = registration_errors(tmp_path / "registered", take / "truth" / "mesh", s["frames"])
    # measured at 640x512 over frames 0-2: skin 0.44 mm, lips 0.63 mm, 99th percentile 1.23 mm
    assert e["rms_vertex_error_mm"] < 0.5 and e["lip_rms_error_mm"] < 0.75 and e["p99_vertex_error_mm"] < 1.5, e


def _one_line_error(capsys):
    err = capsys.readouterr().err.strip()
    assert err.startswith("lipcap: error: ") and "\n" not in err, err
    return err


def test_a_frame_without_a_surface_is_one_line_and_writes_nothing(wrapped, tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["template", str(wrapped["take"]), "--frame", "7", "-o", str(out)]) == 1
    err = _one_line_error(capsys)
    assert "000007.ply" in err and "--frame" in err and not out.exists()


def _copy_frame0(take, dst):
    """A take holding only frame 0's colour images, surface and rig (no truth)."""
    dst.mkdir()
    shutil.copy2(take / "rig.yaml", dst / "rig.yaml")
    (dst / "surfaces").mkdir()
    for ext in ("ply", "json"):
        shutil.copy2(take / "surfaces" / f"000000.{ext}", dst / "surfaces" / f"000000.{ext}")
    for cam in ("left_colour", "right_colour"):
        (dst / "images" / cam).mkdir(parents=True)
        shutil.copy2(take / "images" / cam / "000000.png", dst / "images" / cam / "000000.png")
    return dst


def test_a_frame_without_painted_markers_is_refused(wrapped, tmp_path, capsys):
    import cv2

    t = _copy_frame0(wrapped["take"], tmp_path / "take")
    for cam in ("left_colour", "right_colour"):
        p = t / "images" / cam / "000000.png"
        grey = cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2GRAY)
        cv2.imwrite(str(p), cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))  # no blue left anywhere
    out = tmp_path / "tpl"
    assert main(["template", str(t), "--frame", "0", "-o", str(out)]) == 1
    err = _one_line_error(capsys)
    assert "0 point markers found" in err and "--frame" in err and not out.exists()


def _dense_skin(face, n=300_000):
    import open3d as o3d

    skin = np.zeros(len(face.vertices), bool)
    skin[face.groups["skin"]] = True
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(face.vertices),
                                  o3d.utility.Vector3iVector(face.faces[skin[face.faces].all(1)]))
    return np.asarray(m.sample_points_uniformly(n).points)


def test_lip_gap_is_small_at_rest_and_the_opening_when_the_lips_part():
    base = read_base_mesh()
    surface = _dense_skin(build_face(subject=1))
    assert lip_gap_mm(surface, base) <= 1.5  # the lips' 1.5 mm rest gap at most
    # part the lips by 6 mm: everything below the contact line moves down, leaving nothing between them
    lower = surface[:, 1] < 0
    opened = np.r_[surface[~lower], surface[lower] - [0.0, 6.0, 0.0]]
    assert 5.5 <= lip_gap_mm(opened, base) <= 7.5


@pytest.fixture(scope="module")
def open_mouth(tmp_path_factory):
    """A one-frame take of the subject with the jaw opened 5 degrees (lips about 9 mm apart)."""
    from capture.reconstruct import reconstruct_take
    from lipcap.meshseq import Sentence
    from lipcap.phones import Phone
    from sample_rigs.articulation import LipModel

    root = tmp_path_factory.mktemp("open")
    model = LipModel(build_face(subject=1))
    params = np.array([[5.0, 0, 0, 0, 0, 0]])
    assert model.aperture(params)[0] > 8.0
    write_mesh_sequence(root / "seq", model.deform(params), model.face.faces, model.face.groups,
                        meta={"generator": {"subject": 1}},
                        sentences=[Sentence("s0", 0, 1, phones=[Phone(0.0, 1 / 60, "aa")])])
    assert main(["rig", "render", "--seconds", str(1 / 60), "--width", "640", "--height", "512", "--seed", "5",
                 "--mesh", str(root / "seq"), "--jobs", "1", "--out", str(root / "take")]) == 0
    shutil.copy2(root / "take" / "truth" / "rig.yaml", root / "take" / "rig.yaml")  # the take's calibration
    reconstruct_take(root / "take", jobs=1, progress=False, options=ReconstructOptions(method="sgbm"))
    return root / "take"


def test_an_open_mouth_is_refused_with_its_gap(open_mouth, tmp_path, capsys):
    out = tmp_path / "tpl"
    assert main(["template", str(open_mouth), "--frame", "0", "-o", str(out)]) == 1
    err = _one_line_error(capsys)
    assert "mouth is open" in err and "mm apart" in err and "--frame" in err and not out.exists()
    gap = float(err.split("(lips ")[1].split(" mm")[0])
    assert 7.0 < gap < 14.0  # about the 9 mm the lips stand apart, plus the rest crack


def test_a_further_frame_with_the_mouth_open_is_left_out_with_its_reason(wrapped, open_mouth, tmp_path, capsys):
    # the module's take with its frame 1 replaced by the open-mouth take's frame 0 (the same rig)
    take = tmp_path / "take"
    shutil.copytree(wrapped["take"], take, ignore=shutil.ignore_patterns("truth"))
    assert (open_mouth / "rig.yaml").read_bytes() == (take / "rig.yaml").read_bytes()
    for cam in (take / "images").iterdir():
        shutil.copy2(open_mouth / "images" / cam.name / "000000.png", cam / "000001.png")
    for ext in (".ply", ".json"):
        shutil.copy2(open_mouth / "surfaces" / f"000000{ext}", take / "surfaces" / f"000001{ext}")
    capsys.readouterr()
    assert main(["template", str(take), "--frame", "0", "--neutral-frames", "3", "-o", str(tmp_path / "t"), "--json"]) == 0
    said = json.loads(capsys.readouterr().out)
    assert said["frames_averaged"] == [0, 2] and said["frames_left_out"] == [1]
    why = json.loads((tmp_path / "t" / "template.json").read_text())["fit"]["neutral_frames_left_out"]["1"]
    assert "mouth is open at frame 1" in why and "--frame" not in why


def _base_copy(tmp_path, drop=None, sidecar=True):
    src = default_base()
    mesh = tmp_path / "mybase.ply"
    shutil.copy2(src, mesh)
    shutil.copy2(src.with_name("base_face_modes.npy"), tmp_path / "base_face_modes.npy")  # named by the sidecar
    if sidecar:
        side = json.loads(src.with_suffix(".json").read_text())
        if drop:
            side["groups"].pop(drop)
        mesh.with_suffix(".json").write_text(json.dumps(side))
    return mesh


@pytest.mark.parametrize("group", REQUIRED_GROUPS)
def test_a_base_without_a_required_group_names_the_group_and_the_sidecar(tmp_path, group):
    mesh = _base_copy(tmp_path, drop=group)
    with pytest.raises(LipcapError, match=f"{mesh.with_suffix('.json')}: no vertex group '{group}'"):
        read_base_mesh(mesh)


def test_a_base_without_its_sidecar_is_refused_by_the_cli_before_any_work(wrapped, tmp_path, capsys):
    mesh = _base_copy(tmp_path, sidecar=False)
    out = tmp_path / "tpl"
    assert main(["template", str(wrapped["take"]), "--frame", "0", "--base", str(mesh), "-o", str(out)]) == 1
    err = _one_line_error(capsys)
    assert str(mesh.with_suffix(".json")) in err and "sidecar" in err and not out.exists()


@settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.recursive(st.none() | st.booleans() | st.integers(-5, 5000) | st.floats(allow_nan=True) | st.text(max_size=8),
                    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=10), kids, max_size=4),
                    max_leaves=12),
       st.sampled_from(["groups", "lip_outline_mm", "modes", None]))
def test_any_sidecar_gives_a_base_mesh_or_a_lipcap_error(tmp_path_factory, value, key):
    d = tmp_path_factory.mktemp("side")
    mesh = _base_copy(d)
    side = json.loads(mesh.with_suffix(".json").read_text())
    if key is None:
        side = value
    elif key == "groups" and isinstance(value, dict):
        side["groups"].update(value)
    else:
        side[key] = value
    mesh.with_suffix(".json").write_text(json.dumps(side))
    try:
        b = read_base_mesh(mesh)
    except LipcapError as e:
        assert "\n" not in str(e)
    else:
        assert all(g in b.groups for g in REQUIRED_GROUPS)


def test_the_shipped_base_face_is_the_generators_subject_0():
    base = read_base_mesh()
    face = build_face(subject=0)
    assert np.array_equal(base.faces, face.faces)
    assert np.abs(base.vertices - face.vertices).max() < 1e-9
    assert set(base.groups) == set(face.groups)
    for k, v in face.groups.items():
        assert np.array_equal(base.groups[k], v)


def test_the_shipped_lip_modes_are_the_generators_fields_and_move_a_subjects_lips_as_its_parameters_do():
    from sample_rigs.articulation import LipModel

    base = read_base_mesh()
    assert base.mode_names == ("closure", "protrusion", "spread", "raise", "tuck")
    model = LipModel(build_face(subject=0))
    params = np.array([[0.0, 1.2, -0.4, 0.3, 0.2, -0.1]])  # no jaw: the modes are the lip fields alone
    assert np.abs(base.posed(0.0, params[0, 1:]) - model.deform(params, dtype=np.float64)[0]).max() < 1e-5


def _modes_sidecar(tmp_path, modes, array=None):
    mesh = _base_copy(tmp_path)
    side = json.loads(mesh.with_suffix(".json").read_text())
    side["modes"] = modes
    mesh.with_suffix(".json").write_text(json.dumps(side))
    if array is not None:
        np.save(tmp_path / "m.npy", array)
    return mesh


@pytest.mark.parametrize("modes, array, words", [
    ({"file": "nothere.npy", "names": ["closure"]}, None, "nothere.npy: missing"),
    ({"file": "m.npy", "names": ["a", "b"]}, np.zeros((1, 4261, 3)), "expected finite floats of shape [2, 4261, 3]"),
    ({"file": "m.npy", "names": ["a"]}, np.full((1, 4261, 3), np.nan), "expected finite floats"),
    ({"file": "../m.npy", "names": ["a"]}, None, "'modes' must hold 'file'"),
    ({"file": "m.npy", "names": ["a", "a"]}, np.zeros((2, 4261, 3)), "one distinct name per mode"),
])
def test_a_bad_modes_entry_is_one_line_naming_the_file(tmp_path, modes, array, words):
    mesh = _modes_sidecar(tmp_path, modes, array)
    with pytest.raises(LipcapError) as e:
        read_base_mesh(mesh)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_the_template_averages_the_neutral_frames_after_n_and_says_why_it_left_any_out(wrapped, tmp_path):
    from scipy.spatial.transform import Rotation

    take = wrapped["take"]
    rec = json.loads((wrapped["template"] / "template.json").read_text())
    fit = rec["fit"]
    # the take has frames 0-2, all at rest: those are averaged, 3-5 have no surface
    assert fit["neutral_frames_used"] == [0, 1, 2], fit
    assert sorted(fit["neutral_frames_left_out"]) == ["3", "4", "5"]
    assert all("no surface" in why for why in fit["neutral_frames_left_out"].values())
    assert set(rec["inputs"]["neutral"]) == {"1", "2", "3", "4", "5"}
    assert rec["inputs"]["neutral"]["1"]["surface"] and rec["inputs"]["neutral"]["3"]["surface"] is None
    # each further frame's head motion, fitted on the surfaces, against the subject's true motion:
    # SciPy's rotation fit of the true upper face (vertex i is the same point in every frame)
    truth = MeshSequence(take / "truth" / "mesh")
    upper = read_base_mesh().groups["upper_face"]
    T0 = np.asarray(truth.vertices[0], np.float64)[upper]
    single = {}
    for f in (0, 1, 2):
        assert main(["template", str(take), "--frame", str(f), "--neutral-frames", "1", "-o", str(tmp_path / str(f))]) == 0
        single[f] = read_template(tmp_path / str(f)).vertices.astype(np.float64)
    moved = [single[0]]
    for f in (1, 2):
        m = fit["neutral_motion"][str(f)]
        R, t = np.asarray(m["rotation"]), np.asarray(m["translation_vector_mm"])
        Tf = np.asarray(truth.vertices[f], np.float64)[upper]
        rot, _ = Rotation.align_vectors(Tf - Tf.mean(0), T0 - T0.mean(0))
        err = rot.inv() * Rotation.from_matrix(R)
        moved_centre = R @ T0.mean(0) + t
        # measured 0.033 and 0.035 deg off (the true rotations 0.07 and 0.14 deg), the upper face's
        # centre 0.037 and 0.060 mm off (the true motion 0.18 and 0.35 mm)
        true_mm = np.linalg.norm(Tf.mean(0) - T0.mean(0))
        assert np.degrees(err.magnitude()) < 0.06, (f, np.degrees(err.magnitude()))
        assert np.linalg.norm(moved_centre - Tf.mean(0)) < min(0.1, 0.5 * true_mm), (f, moved_centre - Tf.mean(0), true_mm)
        moved.append((single[f] - t) @ R)
        assert abs(m["rotation_deg"] - np.degrees(Rotation.from_matrix(R).magnitude())) < 1e-9
    # the template is the mean of the frames' own wraps, each moved back by its recorded motion
    averaged = read_template(wrapped["template"]).vertices
    assert np.abs(np.mean(moved, 0) - averaged).max() < 1e-4
    assert min(np.abs(X - averaged).max() for X in moved) > 0.05


def test_a_further_frame_whose_lips_moved_is_left_out_of_the_average(wrapped, tmp_path, capsys):
    out = tmp_path / "strict"
    capsys.readouterr()
    assert main(["template", str(wrapped["take"]), "--frame", "0", "--neutral-frames", "3",
                 "--set", "neutral_match_mm=0.001", "-o", str(out), "--json"]) == 0
    said = json.loads(capsys.readouterr().out)
    assert said["frames_averaged"] == [0] and said["frames_left_out"] == [1, 2]
    fit = json.loads((out / "template.json").read_text())["fit"]
    assert fit["neutral_frames_used"] == [0]
    assert set(fit["neutral_frames_left_out"]) == {"1", "2"}
    for f in ("1", "2"):
        assert "lips lie" in fit["neutral_frames_left_out"][f] and fit["neutral_lip_rms_mm"][f] > 0.001
    # frame 0 alone is then the single-frame wrap, to the bit
    assert main(["template", str(wrapped["take"]), "--frame", "0", "--neutral-frames", "1", "-o", str(tmp_path / "one")]) == 0
    assert (out / "mesh/vertices.npy").read_bytes() == (tmp_path / "one" / "mesh/vertices.npy").read_bytes()


def test_the_same_inputs_wrap_the_same_template_byte_for_byte(wrapped, tmp_path):
    # registration keys its frames by the template's content: a rerun of lipcap template must not change it
    for name in ("a", "b"):
        assert main(["template", str(wrapped["take"]), "--frame", "0", "-o", str(tmp_path / name)]) == 0
    for rel in ("mesh/vertices.npy", "markers.json", "articulation/modes.npy"):
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    fits = [json.loads((tmp_path / n / "template.json").read_text())["fit"] for n in ("a", "b")]
    assert fits[0] == fits[1]  # the fitted jaw angle and lip modes too, to the last bit


def test_a_base_without_modes_wraps_as_with_modes_switched_off(wrapped, tmp_path):
    mesh = _base_copy(tmp_path)
    side = json.loads(mesh.with_suffix(".json").read_text())
    side.pop("modes")
    mesh.with_suffix(".json").write_text(json.dumps(side))
    assert read_base_mesh(mesh).modes is None
    take = wrapped["take"]
    assert main(["template", str(take), "--frame", "0", "--base", str(mesh), "--neutral-frames", "1",
                 "-o", str(tmp_path / "plain")]) == 0
    assert main(["template", str(take), "--frame", "0", "--set", "lip_modes=false", "--neutral-frames", "1",
                 "-o", str(tmp_path / "off")]) == 0
    a, b = read_template(tmp_path / "plain").vertices, read_template(tmp_path / "off").vertices
    assert np.abs(a - b).max() < 1e-6
    rec = json.loads((tmp_path / "plain" / "template.json").read_text())
    assert rec["fit"]["lip_modes"] == {} and "base_modes" not in rec["inputs"]


def test_subjects_share_the_topology_and_differ_by_smooth_normal_offsets_of_a_few_mm():
    from sample_rigs.render import vertex_normals

    base = build_face(subject=0)
    for s in (1, 2, 3):
        f = build_face(subject=s)
        assert np.array_equal(f.faces, base.faces)
        assert all(np.array_equal(f.groups[k], base.groups[k]) for k in base.groups)
        d = f.vertices - base.vertices
        size = np.linalg.norm(d, axis=1)
        assert 1.0 < size.max() < 6.0
        n = vertex_normals(base.vertices, base.faces)
        tangential = np.linalg.norm(d - np.einsum("ij,ij->i", d, n)[:, None] * n, axis=1)
        assert tangential.max() < 1e-9  # along the normal: vertex i stays the same anatomical point
        e = np.unique(np.sort(np.r_[base.faces[:, :2], base.faces[:, 1:], base.faces[:, ::2]], axis=1), axis=0)
        step = np.linalg.norm(base.vertices[e[:, 0]] - base.vertices[e[:, 1]], axis=1)
        jump = np.linalg.norm(d[e[:, 0]] - d[e[:, 1]], axis=1)
        assert np.percentile(jump / step, 99) < 0.35 and (jump / step).max() < 1.0  # smooth: mm over cm (creases aside)


def test_a_rendered_take_is_another_subject_than_the_base(wrapped):
    take = wrapped["take"]
    info = json.loads((take / "take.json").read_text())
    assert info["subject"] == 1
    ref = np.load(take / "truth" / "reference.npy")
    assert np.abs(ref - build_face(subject=1).vertices).max() < 1e-9
    assert np.linalg.norm(ref - read_base_mesh().vertices, axis=1).max() > 1.0


def test_a_single_frame_mesh_records_its_subject_for_rendering(tmp_path):
    from sample_rigs.take import _generated_subject

    face = build_face(subject=0)
    write_mesh_sequence(tmp_path / "m", face.vertices[None], face.faces, face.groups, meta={"generator": {"subject": 3}})
    assert _generated_subject(tmp_path / "m") == 3


def test_an_obj_base_reads_as_the_same_mesh_as_its_ply(tmp_path):
    base = read_base_mesh()
    obj = tmp_path / "mine.obj"
    lines = ["# a base face"] + [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in base.vertices]
    lines += [f"f {a + 1}/{a + 1} {b + 1} {c - len(base.vertices)}" for a, b, c in base.faces]  # slashes, negative index
    obj.write_text("\n".join(lines) + "\n")
    shutil.copy2(default_base().with_suffix(".json"), obj.with_suffix(".json"))
    shutil.copy2(default_base().with_name("base_face_modes.npy"), tmp_path / "base_face_modes.npy")
    got = read_base_mesh(obj)
    assert np.array_equal(got.faces, base.faces) and np.abs(got.vertices - base.vertices).max() < 1e-8
    (tmp_path / "bad.stl").write_text("solid x")
    with pytest.raises(LipcapError, match="must be a .ply or .obj"):
        read_base_mesh(tmp_path / "bad.stl")
    obj.write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    with pytest.raises(LipcapError, match="names a vertex the file does not have"):
        read_base_mesh(obj)


_OBJ_LINES = st.one_of(
    st.builds(lambda xs: "v " + " ".join(xs), st.lists(st.sampled_from(["0", "1.5", "-2", "nan", "inf", "x", "1e400"]),
                                                       max_size=4)),
    st.builds(lambda xs: "f " + " ".join(xs), st.lists(st.sampled_from(["1", "2", "3", "-1", "0", "4/1", "2//3", "a", "9"]),
                                                       max_size=5)),
    st.sampled_from(["", "# c", "vn 0 0 1", "vt 0 0", "o x", "g y", "s off"]),
    st.text(max_size=12),
)


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_OBJ_LINES, max_size=12))
def test_any_obj_gives_a_base_mesh_or_a_lipcap_error(tmp_path_factory, lines):
    d = tmp_path_factory.mktemp("obj")
    obj = d / "m.obj"
    obj.write_text("\n".join(lines))
    obj.with_suffix(".json").write_text(json.dumps({"groups": {g: [0] for g in REQUIRED_GROUPS}}))
    try:
        b = read_base_mesh(obj)
    except LipcapError as e:
        assert "\n" not in str(e)
    else:
        assert len(b.faces) and b.faces.max() < len(b.vertices) and np.isfinite(b.vertices).all()


def test_clean_markers_drops_pieces_of_the_lip_outline_and_keeps_one_of_a_double():
    from registration.wrap import clean_markers

    rng = np.random.default_rng(1)
    # a grid of true dots 12 mm apart on the plane z = 0, and a lip outline (a circle of 20 mm) among them
    true = np.array([(x, y, 0.0) for x in range(-36, 37, 12) for y in range(-36, 37, 12)], float)
    t = np.linspace(0, 2 * np.pi, 400)
    outline = np.stack([25 * np.cos(t), 25 * np.sin(t), np.zeros_like(t)], 1)
    true = true[np.abs(np.linalg.norm(true[:, :2], axis=1) - 25) > 5]
    surface = np.concatenate([rng.uniform(-40, 40, (20000, 2)), np.zeros((20000, 1))], 1)
    piece = outline[[37]] + [0.3, 0.0, 0.0]  # a blob of the outline read as a dot
    double = true[[3]] + [2.0, 1.5, 1.7]  # the same dot lifted twice, once 1.7 mm off the skin
    got = clean_markers(np.concatenate([double, true, piece]), outline, spacing_mm=4.0, clearance_mm=2.0,
                        surface=surface)
    assert len(got) == len(true)
    np.testing.assert_allclose(np.sort(got, axis=0), np.sort(true, axis=0))
    # the rules off: every point kept
    assert len(clean_markers(np.concatenate([double, true, piece]), outline, spacing_mm=0, clearance_mm=0)) == len(true) + 2


def test_template_carries_the_bases_articulation_in_its_own_frame(wrapped):
    t = read_template(wrapped["template"])
    art = t.articulation
    base = read_base_mesh()
    rec = json.loads((wrapped["template"] / "template.json").read_text())
    assert art is not None and art["mode_names"] == list(base.mode_names)
    assert art["jaw"]["open_deg"] == pytest.approx(rec["fit"]["jaw_open_deg"])
    np.testing.assert_allclose(art["coefficients"], [rec["fit"]["lip_modes"][n] for n in base.mode_names])
    # the jaw opened by 8 degrees from the base's frame and from the template's must move the same skin alike:
    # the template's frame is the rig's, the base's rotated and shifted onto it (rigid: scale 1)
    from registration.articulate import articulated

    R, tt = rigid_fit(base.vertices, t.vertices)
    a0 = art["jaw"]["open_deg"]
    base_move = (base.posed(a0 + 8.0) - base.posed(a0)) @ R.T
    p = np.concatenate([[a0 + 8.0], art["coefficients"]])
    tpl_move = articulated(t.vertices, art, p) - t.vertices
    moved = np.linalg.norm(base_move, axis=1) > 0.5
    assert moved.sum() > 200
    err = np.linalg.norm(tpl_move[moved] - base_move[moved], axis=1)
    # the template's skin lies a few mm from the base's, so the rotation about the hinge differs a little
    # (measured: median 0.11 mm, largest 0.18 mm, for motions of up to several mm)
    rel = err / np.linalg.norm(base_move[moved], axis=1)
    assert np.median(rel) < 0.1 and err.max() < 0.5, (np.median(rel), err.max())


def test_the_articulation_fit_recovers_a_known_jaw_and_lip_posture(wrapped):
    from registration.articulate import articulated, fit_articulation

    t = read_template(wrapped["template"])
    art = t.articulation
    rng = np.random.default_rng(3)
    modes = np.clip(art["coefficients"] + [-1.0, -0.8, 0.5, 0.6, 0.0], -2.9, 2.9)  # within the fit's bounds (3)
    truth = np.concatenate([[art["jaw"]["open_deg"] + 9.0], modes])
    X = articulated(t.vertices, art, truth)
    skin = np.setdiff1d(t.groups["skin"], t.groups.get("cavity", []))
    # observations of that posture: markers with 0.2 mm noise, the lip contour densely, the skin as a surface
    P3 = t.marker_positions(X)[t.points] + rng.normal(0, 0.2, (len(t.points), 3))
    curve = t.marker_positions(X)[t.contour]
    sv = X[skin] + rng.normal(0, 0.05, (len(skin), 3))
    sn = vertex_normals(X, t.faces)[skin]
    got, info = fit_articulation(t, t.vertices, np.eye(3), np.zeros(3), P3, curve, sv, sn, data_vertices=skin)
    assert info["jaw_open_deg"] == pytest.approx(truth[0], abs=0.5)
    # closure and upper-lip raise move the lips' meeting line alike, so they trade off; the others are pinned
    for k, n in enumerate(art["mode_names"]):
        if n in ("protrusion", "spread", "tuck"):
            assert info["lip_modes"][n] == pytest.approx(truth[1 + k], abs=0.3), (n, info)
    lips = t.groups["lips"]
    assert np.sqrt(np.mean(np.sum((got - X) ** 2, 1))) < 0.1  # measured 0.04 mm
    assert np.sqrt(np.mean(np.sum((got[lips] - X[lips]) ** 2, 1))) < 0.2
    # from the template unarticulated, the skin was far off
    assert np.sqrt(np.mean(np.sum((t.vertices - X) ** 2, 1))) > 1.0


@pytest.mark.parametrize("damage", ["json", "weights", "modes", "text"])
def test_a_damaged_articulation_is_a_one_line_error_naming_its_file(wrapped, tmp_path, damage):
    bad = tmp_path / "template"
    shutil.copytree(wrapped["template"], bad)
    if damage == "json":
        (bad / "articulation.json").write_text('{"jaw": {"hinge_mm": [0, 0]}, "mode_names": [], "coefficients": []}')
        name = "articulation.json"
    elif damage == "text":  # the right shape, but words
        n = len(read_template(wrapped["template"]).vertices)
        np.save(bad / "articulation" / "jaw_weights.npy", np.full(n, "x"))
        name = "jaw_weights.npy"
    else:
        np.save(bad / "articulation" / f"{'jaw_weights' if damage == 'weights' else 'modes'}.npy", np.zeros((3, 2)))
        name = "jaw_weights.npy" if damage == "weights" else "modes.npy"
    with pytest.raises(LipcapError) as e:
        read_template(bad)
    assert name in str(e.value) and "\n" not in str(e.value)


def test_an_opened_jaw_is_registered_from_its_articulated_start_not_pulled_back_to_the_template(wrapped):
    """A frame whose jaw opened by 8 degrees and lips rounded: the dense fit from the articulated start
    (also its rest shape) against the same fit from the template posed rigidly."""
    from registration.articulate import articulated, fit_articulation
    from registration.options import RegisterOptions
    from registration.take import _fit_frame

    t = read_template(wrapped["template"])
    art = t.articulation
    p = np.concatenate([[art["jaw"]["open_deg"] + 8.0], np.clip(art["coefficients"] + [0, 1.5, -0.5, 0, 0], -8, 8)])
    X = articulated(t.vertices, art, p)
    skin = np.setdiff1d(t.groups["skin"], t.groups.get("cavity", []))
    seen = skin  # the surface: every skin vertex of the true frame
    P3 = t.marker_positions(X)[t.points]
    curve = t.marker_positions(X)[t.contour]
    sv, sn = X[seen], vertex_normals(X, t.faces)[seen]
    fit = RegisterOptions()
    start, _ = fit_articulation(t, t.vertices, np.eye(3), np.zeros(3), P3, curve, sv, sn, data_vertices=seen)
    with_art, _ = _fit_frame(t, start, sv, sn, P3, curve, seen, fit, rest=start)
    without, _ = _fit_frame(t, t.vertices.copy(), sv, sn, P3, curve, seen, fit)
    lips = np.setdiff1d(t.groups["lips"], t.groups.get("cavity", []))

    def rms(Y, idx):
        return float(np.sqrt(np.mean(np.sum((Y[idx] - X[idx]) ** 2, 1))))

    # measured: 0.0003 and 0.0006 mm from the articulated start, 2.81 and 1.26 mm from the template
    assert rms(with_art, skin) < 0.15 and rms(with_art, lips) < 0.25, (rms(with_art, skin), rms(with_art, lips))
    # from the neutral template the skin slides along itself: several times the error
    assert rms(without, skin) > 2 * rms(with_art, skin) and rms(without, lips) > 2 * rms(with_art, lips)


def test_a_resumed_warm_started_run_gives_the_files_of_a_fresh_one(wrapped, tmp_path):
    """start=previous from a wrapped (articulated) template: each frame starts from the previous result moved
    as the articulated shape moved. A run whose first fitted frame follows a reused one works that frame's
    shape out again, so it writes what a fresh run writes."""
    from registration.options import RegisterOptions

    opts = RegisterOptions(iterations=2, rounds=1, start="previous")
    take = tmp_path / "take"
    shutil.copytree(wrapped["take"], take, ignore=shutil.ignore_patterns("registered*"))
    register_take(take, wrapped["template"], jobs=1, progress=False, options=opts)
    work = take / "registered.work"
    assert all("articulation" in json.loads((work / f"{f:06d}.json").read_text())["info"] for f in range(3))
    rec = take / "surfaces" / "000001.json"
    d = json.loads(rec.read_text())
    d["fusion"]["overlap_rms_separation_mm"] *= 1.5  # frame 1 reads as noisier: it and frame 2 are redone
    rec.write_text(json.dumps(d))
    s = register_take(take, wrapped["template"], jobs=1, progress=False, options=opts)
    assert s["reused"] == 1 and s["redone"] == {"inputs": 1, "previous": 1}
    fresh = tmp_path / "fresh"
    shutil.copytree(take, fresh, ignore=shutil.ignore_patterns("registered*"))
    f = register_take(fresh, wrapped["template"], jobs=1, progress=False, options=opts)
    assert f["redone"] == {"new": 3}
    a = MeshSequence(take / "registered").vertices[:]
    b = MeshSequence(fresh / "registered").vertices[:]
    assert np.array_equal(a, b)
