"""The registration stage on a rendered and reconstructed take, against its truth."""


import numpy as np
import pytest

from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence
from registration.bench import registration_errors
from registration.layout import read_template
from registration.take import register_take
from sample_rigs.template import template_from_truth

# every test reads the module's reconstructed and registered take (render, reconstruct, register)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    root = tmp_path_factory.mktemp("regtake")
    take = root / "take"
    # 640x512 IR, 480x384 colour: point markers are 4-6 px across. The base face as the subject, as
    # these figures were measured (the wrapped template of another subject: tests/test_template_wrap.py)
    assert main(["rig", "render", "--seconds", "0.05", "--width", "640", "--height", "512", "--seed", "7",
                 "--subject", "0", "--jobs", "2", "--out", str(take)]) == 0
    rig = take / "truth" / "rig.yaml"  # judged against the truth: reconstructed and registered with its rig
    assert main(["reconstruct", str(take), "--jobs", "2", "--rig", str(rig)]) == 0
    tpl = template_from_truth(take, root / "template")
    summary = register_take(take, tpl, jobs=1, progress=False, rig=rig)
    return take, tpl, summary


def test_markers_are_tracked_with_stable_identities_at_subpixel_accuracy(take):
    root, tpl, _ = take
    t = read_template(tpl)
    for cam in ("left_colour", "right_colour"):
        got = np.load(root / "registered.work" / f"markers_uv_{cam}.npy")
        truth = np.load(root / "truth" / "markers_uv" / f"{cam}.npy")[:, t.points]
        visible = np.load(root / "truth" / "markers_visible" / f"{cam}.npy")[:, t.points]
        err = np.linalg.norm(got - truth, axis=2)
        found = np.isfinite(err)
        assert found.sum() >= 0.5 * visible.sum()
        assert np.median(err[found]) < 0.25  # measured about 0.07 px
        assert err[found].max() < 1.0  # an identity swap would be several px


def test_registered_frames_are_close_to_the_true_mesh(take):
    root, tpl, summary = take
    frames = summary["frames"]
    errs = registration_errors(root / "registered", root / "truth" / "mesh", frames)
    truth = MeshSequence(root / "truth" / "mesh")
    rest = np.asarray(MeshSequence(tpl / "mesh").vertices[0], np.float64)
    skin = truth.group("skin")
    unreg = np.sqrt(np.mean(np.linalg.norm(np.asarray(truth.vertices)[frames][:, skin] - rest[skin], axis=2) ** 2))
    # measured at 640x512: 0.49 mm over the skin and 0.59 mm over the lips, against 3.7 mm
    # for the unregistered template
    assert errs["rms_vertex_error_mm"] < 0.3 * unreg
    assert errs["rms_vertex_error_mm"] < 0.8
    assert errs["lip_rms_error_mm"] < 1.0
    reg = MeshSequence(root / "registered")
    assert reg.n_frames == len(frames) and np.array_equal(reg.faces, truth.faces)


def test_rerun_resumes_from_finished_frames(take):
    root, tpl, summary = take
    before = (root / "registered" / "vertices.npy").read_bytes()
    again = register_take(root, tpl, jobs=1, progress=False, rig=root / "truth" / "rig.yaml")
    assert again["frames"] == summary["frames"]
    assert (root / "registered" / "vertices.npy").read_bytes() == before


def test_a_take_without_surfaces_is_a_one_line_error(tmp_path, take):
    _, tpl, _ = take
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "rig.yaml").write_text((take[0] / "truth" / "rig.yaml").read_text())
    with pytest.raises(LipcapError, match="no surfaces: run 'lipcap reconstruct"):
        register_take(tmp_path / "t", tpl, progress=False)
