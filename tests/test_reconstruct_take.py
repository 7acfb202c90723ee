"""The reconstruction stage on a rendered take, against its exact truth.

The take is rendered at 320 x 256 (a quarter of the real 1280 x 1024 in
each direction), so the focal length in pixels is a quarter and the
physical depth error for a given sub-pixel disparity error is four times
that of the full-resolution rig: the tolerances below are the project's
floors scaled by four (median 0.4 mm, surface 1.2 mm), the RMS relaxed
further at the ellipsoid's grazing rim, which is a few pixels wide at this
size; completeness is held to the project's 0.95. The full-resolution floors are measured by
``lipcap bench reconstruct``.
"""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from capture.options import ReconstructOptions
from capture.reconstruct import depth_errors, reconstruct_take, seen_by_both, surface_errors
from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.rigfile import read_rig
from scenes import face_mesh, make_take


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    root = tmp_path_factory.mktemp("take")
    make_take(root, frames=2, width=320, height=256, noise=1.5, seed=4)
    return root


def _copy_images(take, dst):
    shutil.copytree(take / "images", dst / "images")
    shutil.copy(take / "rig.yaml", dst / "rig.yaml")
    return dst


def _pair_errors(root, rig, depth_dir, frame=0):
    out = []
    for a, b in rig.pairs:
        za = np.load(root / "truth" / "depth" / a / f"{frame:06d}.npy")
        zb = np.load(root / "truth" / "depth" / b / f"{frame:06d}.npy")
        mask = seen_by_both(za, rig[a], zb, rig[b])
        z = np.load(root / depth_dir / a / f"{frame:06d}.npy")
        out.append((z - za)[mask])
    return np.concatenate(out)


def test_depth_and_fused_surface_match_truth(take):
    summary = reconstruct_take(take, jobs=1, save_depth=True, progress=False)
    assert summary["failures"] == [] and summary["done"] == [0, 1]
    rig = read_rig(take / "rig.yaml")
    for frame in (0, 1):
        e = _pair_errors(take, rig, "depth", frame)
        fig = depth_errors(e, np.zeros_like(e), np.ones(e.shape, bool))
        assert fig["median_abs_depth_error_mm"] <= 0.4
        assert fig["rms_depth_error_mm"] <= 2.0
        assert fig["completeness"] >= 0.95  # the project's floor; 0.956 with growth (grow_tries 2), 0.943 without it
        V, F = face_mesh(frame)
        s = surface_errors(take / "surfaces" / f"{frame:06d}.ply", V, F)
        assert s["surface_rms_mm"] <= 1.2
        assert s["vertices"] > 5000  # every second pixel of both pods, overlap kept once
    q = (take / "surfaces" / "quality.json").read_text()
    assert '"overlap_median_separation_mm"' in q


def test_speckle_matcher_rms_is_at_most_half_of_sgbm(take, tmp_path):
    root = _copy_images(take, tmp_path)
    shutil.copytree(take / "truth", root / "truth")
    rig = read_rig(root / "rig.yaml")
    reconstruct_take(root, frames="0:1", jobs=1, save_depth=True, progress=False)
    reconstruct_take(root, frames="0:1", jobs=1, save_depth=True, progress=False,
                     options=ReconstructOptions(method="sgbm"),
                     out="surfaces_sgbm", depth_out="depth_sgbm", confidence_out="confidence_sgbm")
    e = _pair_errors(root, rig, "depth")
    es = _pair_errors(root, rig, "depth_sgbm")
    rms = np.sqrt(np.nanmean(e**2))
    rms_sgbm = np.sqrt(np.nanmean(es**2))
    assert rms <= 0.5 * rms_sgbm, (rms, rms_sgbm)


def test_resume_skips_finished_frames_and_redoes_unfinished(take, tmp_path):
    root = _copy_images(take, tmp_path)
    first = reconstruct_take(root, frames="0:1", jobs=1, progress=False)
    assert first["done"] == [0]
    ply0 = root / "surfaces" / "000000.ply"
    stamp = ply0.stat().st_mtime_ns
    second = reconstruct_take(root, jobs=1, progress=False)
    assert second["skipped"] == [0] and second["done"] == [1]
    assert ply0.stat().st_mtime_ns == stamp
    (root / "surfaces" / "000001.ply").unlink()  # interrupted after the figures (written first), before the mesh
    third = reconstruct_take(root, jobs=1, progress=False)
    assert third["done"] == [1] and third["skipped"] == [0]
    # no temporary file left (the saved disparities of .prior/ are the next frames' priors)
    left = [p for p in (root / "surfaces").rglob(".*") if p.name != ".prior"]
    assert not left and not (root / "surfaces" / ".prior").exists()  # the temporal prior is off by default


def test_bad_frames_fail_alone_with_the_file_named(take, tmp_path, capsys):
    root = _copy_images(take, tmp_path)
    bad = root / "images" / "left_ir1" / "000001.png"
    bad.write_bytes(bad.read_bytes()[:200])  # truncated PNG
    rc = main(["reconstruct", str(root), "--jobs", "1"])
    err = capsys.readouterr().err
    assert rc == 1
    assert (root / "surfaces" / "000000.ply").is_file()
    lines = [ln for ln in err.splitlines() if "frame 1 failed" in ln]
    assert len(lines) == 1 and str(bad) in lines[0] and "corrupt" in lines[0]
    # a missing image and an image of the wrong size
    bad.unlink()
    r2 = root / "images" / "right_ir0" / "000001.png"
    rc = main(["reconstruct", str(root), "--jobs", "1"])
    assert rc == 1 and f"{bad}: image missing" in capsys.readouterr().err
    shutil.copy(take / "images" / "left_ir1" / "000001.png", bad)
    cv2.imwrite(str(r2), np.zeros((100, 120), np.uint8))
    rc = main(["reconstruct", str(root), "--jobs", "1"])
    err = capsys.readouterr().err
    assert rc == 1 and f"{r2}: image is 120x100 but rig.yaml gives 320x256" in err


def test_rig_that_does_not_match_the_camera_folders_is_refused(take, tmp_path, capsys):
    root = _copy_images(take, tmp_path)
    (root / "images" / "right_ir1").rename(root / "images" / "right_ir9")
    with pytest.raises(LipcapError, match="rig.yaml: camera 'right_ir1' has no folder"):
        reconstruct_take(root, jobs=1, progress=False)
    shutil.copytree(root / "images" / "right_ir9", root / "images" / "right_ir1")
    assert main(["reconstruct", str(root)]) == 1
    assert "rig.yaml has no camera 'right_ir9'" in capsys.readouterr().err
    assert not (root / "surfaces").exists()


def _renderer_has_takes():
    from lipcap.cli import build_parser

    try:
        build_parser().parse_args(["rig", "render", "--seconds", "0.01", "--out", "x"])
    except SystemExit:
        return False
    return True


@pytest.mark.slow
@pytest.mark.skipif(not _renderer_has_takes(), reason="lipcap rig render (sample_rigs takes) is not available")
def test_take_rendered_by_sample_rigs_is_reconstructed(tmp_path):
    """The sample_rigs talking face at 320 x 256 (tolerances scaled by four as above)."""
    from lipcap.meshseq import MeshSequence

    take = tmp_path / "take"
    assert main(["rig", "render", "--seconds", "0.017", "--out", str(take), "--width", "320", "--height", "256",
                 "--jobs", "1"]) == 0
    summary = reconstruct_take(take, frames="0:1", jobs=1, save_depth=True, progress=False, rig=take / "truth" / "rig.yaml")
    assert summary["failures"] == []
    rig = read_rig(take / "truth" / "rig.yaml")
    e = _pair_errors(take, rig, "depth")
    assert np.nanmedian(np.abs(e)) <= 0.4
    assert np.isfinite(e).mean() >= 0.85
    seq = MeshSequence(take / "truth" / "mesh")
    s = surface_errors(take / "surfaces" / "000000.ply", np.asarray(seq.vertices[0]), seq.faces)
    assert s["surface_rms_mm"] <= 1.2
