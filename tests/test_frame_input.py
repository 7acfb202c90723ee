"""A user's own frames: any numbered names, JPEG/TIFF/16-bit, one video per camera, views by frame number.

A small synthetic speckle take (160 x 128, two frames) is reconstructed on
its original ``<frame:06d>.png`` names; the same images renamed, converted
and packed into lossless videos must give the same surfaces.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from capture.reconstruct import surface_errors
from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.frames import VideoFrame, list_frames, parse_pattern, read_frame
from lipcap.ply import read_ply_mesh
from scenes import face_mesh, make_take

CAMERAS = ("left_ir0", "left_ir1", "right_ir0", "right_ir1")


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    root = tmp_path_factory.mktemp("frames") / "take"
    make_take(root, frames=2, width=160, height=128, noise=1.5, seed=4)
    assert main(["reconstruct", str(root), "--jobs", "1"]) == 0
    return root


def _rebuilt(take, dst, convert):
    """A copy of ``take``'s rig.yaml with each image ``images/<cam>/<f>.png`` passed through ``convert``."""
    dst.mkdir(parents=True)
    shutil.copy(take / "rig.yaml", dst / "rig.yaml")
    for cam in CAMERAS:
        (dst / "images" / cam).mkdir(parents=True, exist_ok=True)
        for p in sorted((take / "images" / cam).glob("*.png")):
            convert(cam, int(p.stem), cv2.imread(str(p), cv2.IMREAD_UNCHANGED), dst / "images")
    return dst


def _same_surfaces(a, b, frames=(0, 1)):
    for f in frames:
        va, fa, na = read_ply_mesh(a / "surfaces" / f"{f:06d}.ply")
        vb, fb, nb = read_ply_mesh(b / "surfaces" / f"{f:06d}.ply")
        assert np.array_equal(va, vb) and np.array_equal(fa, fb) and np.array_equal(na, nb), f"frame {f} differs"


def _write(path, img, *params):
    assert cv2.imwrite(str(path), img, list(params))


@pytest.mark.parametrize("name,suffix", [("cam_{f:04d}", ".png"), ("{cam}_{f:06d}", ".png"), ("img-{f}", ".tif"),
                                         ("frame_{f:04d}", ".tiff")])
def test_renamed_and_tiff_frames_give_the_same_surfaces(take, tmp_path, name, suffix):
    def convert(cam, f, img, images):
        _write(images / cam / (name.format(f=f, cam=cam) + suffix), img)

    dst = _rebuilt(take, tmp_path / "t", convert)
    (dst / "images" / CAMERAS[0] / "notes.txt").write_text("not a frame")  # ignored
    assert main(["reconstruct", str(dst), "--jobs", "1"]) == 0
    _same_surfaces(take, dst)


def test_sixteen_bit_frames_give_the_same_surfaces(take, tmp_path):
    def convert(cam, f, img, images):
        _write(images / cam / f"{f:06d}.png", img.astype(np.uint16) * 257)  # the same intensities at 16 bit

    dst = _rebuilt(take, tmp_path / "t", convert)
    assert read_frame(dst / "images" / CAMERAS[0] / "000000.png").dtype == np.uint16
    assert main(["reconstruct", str(dst), "--jobs", "1"]) == 0
    _same_surfaces(take, dst)


def test_jpeg_frames_are_close_to_the_truth(take, tmp_path):
    def convert(cam, f, img, images):
        _write(images / cam / f"{cam}_{f:06d}.jpg", img, cv2.IMWRITE_JPEG_QUALITY, 100)

    dst = _rebuilt(take, tmp_path / "t", convert)
    assert main(["reconstruct", str(dst), "--jobs", "1"]) == 0
    for f in (0, 1):
        V, F = face_mesh(f)
        png = surface_errors(take / "surfaces" / f"{f:06d}.ply", V, F)
        jpg = surface_errors(dst / "surfaces" / f"{f:06d}.ply", V, F)
        # JPEG's 8x8 quantisation at quality 100 perturbs the speckle by about one grey level: measured
        # 0.157 / 0.160 mm median distance to the truth against the PNGs' 0.156 / 0.152 mm, 1 % fewer vertices
        assert jpg["surface_median_mm"] <= min(png["surface_median_mm"] + 0.02, 0.25)
        assert jpg["vertices"] >= 0.98 * png["vertices"]


def _write_video(path, frames, *, sixteen=False):
    """Lossless video: FFV1 in .mkv (grey, 8 or 16 bit) or libx264rgb -crf 0 in .mp4 (RGB)."""
    import imageio_ffmpeg

    h, w = frames[0].shape[:2]
    if path.suffix == ".mkv":
        fmt = "gray16le" if sixteen else "gray"
        kw = {"codec": "ffv1", "pix_fmt_in": fmt, "pix_fmt_out": fmt}
        frames = [np.ascontiguousarray(f) for f in frames]
    else:
        kw = {"codec": "libx264rgb", "pix_fmt_in": "rgb24", "pix_fmt_out": "rgb24", "output_params": ["-crf", "0"]}
        frames = [np.ascontiguousarray(np.repeat(f[..., None], 3, 2)) for f in frames]
    wr = imageio_ffmpeg.write_frames(str(path), (w, h), fps=25, macro_block_size=1, quality=None, **kw)
    wr.send(None)
    for f in frames:
        wr.send(f)
    wr.close()


@pytest.mark.parametrize("layout", ["<camera>.mkv", "<camera>/video.mp4", "<camera>.mkv 16-bit"])
def test_per_camera_lossless_videos_give_the_same_surfaces(take, tmp_path, layout):
    dst = tmp_path / "t"
    (dst / "images").mkdir(parents=True)
    shutil.copy(take / "rig.yaml", dst / "rig.yaml")
    for cam in CAMERAS:
        imgs = [cv2.imread(str(take / "images" / cam / f"{f:06d}.png"), cv2.IMREAD_UNCHANGED) for f in (0, 1)]
        if layout.endswith("16-bit"):
            imgs = [i.astype(np.uint16) * 257 for i in imgs]
        if layout.startswith("<camera>.mkv"):
            path = dst / "images" / f"{cam}.mkv"
        else:
            (dst / "images" / cam).mkdir()
            path = dst / "images" / cam / "video.mp4"
        _write_video(path, imgs, sixteen=layout.endswith("16-bit"))
        frames = list_frames(dst / "images" / cam)
        assert list(frames) == [0, 1] and frames[1] == VideoFrame(path, 1)
        got = read_frame(frames[1])
        if path.suffix == ".mp4":  # the RGB stream comes back as BGR, each channel the grey image
            assert got.shape[2:] == (3,) and (got == got[..., :1]).all()
            got = got[..., 0]
        assert got.dtype == imgs[1].dtype and np.array_equal(got, imgs[1])  # lossless: frame k of the video is frame k
    assert main(["reconstruct", str(dst), "--jobs", "1"]) == 0
    _same_surfaces(take, dst)


def test_reading_past_a_videos_end_or_a_damaged_video_is_one_line(tmp_path, capsys):
    v = tmp_path / "images" / "cam.mkv"
    v.parent.mkdir()
    _write_video(v, [np.zeros((16, 16), np.uint8)] * 2)
    with pytest.raises(LipcapError, match=r"cam\.mkv frame 5: the video ends before this frame"):
        read_frame(VideoFrame(v, 5))
    v.write_bytes(v.read_bytes()[:40])
    with pytest.raises(LipcapError, match=r"cam\.mkv: not a readable video") as e:
        list_frames(tmp_path / "images" / "cam")
    assert "\n" not in str(e.value)


def test_pattern_chooses_the_frame_files_and_the_cli_takes_it(take, tmp_path, capsys):
    def convert(cam, f, img, images):
        _write(images / cam / f"{f:03d}_{cam}.png", img)  # the number is not the last one in the name
        _write(images / cam / f"{f:03d}_{cam}_thumb.png", img[::2, ::2])

    dst = _rebuilt(take, tmp_path / "t", convert)
    assert main(["reconstruct", str(dst), "--jobs", "1"]) in (1, 2)  # by default the camera name holds the last number
    assert "are both frame" in capsys.readouterr().err
    assert main(["reconstruct", str(dst), "--jobs", "1", "--pattern", "{frame:03d}_{camera}.png"]) == 0
    _same_surfaces(take, dst)
    assert parse_pattern("cam0_{frame:06d}.png").fullmatch("cam0_000012.png").group(1) == "000012"
    assert parse_pattern("cam0_{frame:06d}.png").fullmatch("cam0_12.png") is None


@pytest.mark.parametrize("pattern,why", [("{frame}_{frame}.png", "exactly one {frame}"), ("{view}.png", "unknown field"),
                                         ("a/{frame}.png", "a file name"), ("{frame:x}.png", "not an integer format"),
                                         ("{frame.png", "give e.g.")])
def test_bad_patterns_are_value_errors_naming_the_parameter(tmp_path, pattern, why):
    with pytest.raises(ValueError, match=rf"^pattern .*{why}"):
        list_frames(tmp_path, pattern=pattern)


@pytest.mark.parametrize("a,b", [("1.png", "0001.png"), ("000003.png", "000003.jpg"), ("cam_7.tif", "img-0007.jpeg")])
def test_two_files_of_one_frame_are_an_error_naming_both(tmp_path, capsys, a, b):
    cam = tmp_path / "images" / "cam"
    cam.mkdir(parents=True)
    for n in (a, b):
        _write(cam / n, np.zeros((8, 8), np.uint8))
    with pytest.raises(LipcapError) as e:
        list_frames(cam)
    msg = str(e.value)
    assert str(cam / a) in msg and str(cam / b) in msg and "\n" not in msg


def test_frame_numbers_are_the_last_digits_of_any_image_name(tmp_path):
    names = {"frame_0001.png": 1, "camA_000000.png": 0, "12.tif": 12, "img-0007.jpeg": 7, "x9y_0020.TIFF": 20}
    for n in names:
        _write(tmp_path / n, np.zeros((4, 4), np.uint8))
    for n in ("readme.txt", "board.png", ".hidden_5.png", "3.npy"):
        (tmp_path / n).write_bytes(b"x")
    got = list_frames(tmp_path)
    assert {k: v.name for k, v in got.items()} == {v: k for k, v in names.items()}
    assert list(got) == sorted(got)


def test_a_camera_with_a_video_and_images_or_two_videos_is_refused(tmp_path):
    cam = tmp_path / "images" / "cam"
    cam.mkdir(parents=True)
    _write_video(tmp_path / "images" / "cam.mkv", [np.zeros((16, 16), np.uint8)])
    assert list(list_frames(cam)) == [0]
    _write(cam / "000000.png", np.zeros((16, 16), np.uint8))
    with pytest.raises(LipcapError, match=r"camera cam has both a video \(.*cam\.mkv\) and images"):
        list_frames(cam)
    (cam / "000000.png").unlink()
    shutil.copy(tmp_path / "images" / "cam.mkv", cam / "video.mkv")
    with pytest.raises(LipcapError, match=r"camera cam: two videos"):
        list_frames(cam)


def test_frame_numbers_longer_than_nine_digits_are_refused(tmp_path):
    _write(tmp_path / "shot_20240101123000.png", np.zeros((4, 4), np.uint8))
    with pytest.raises(LipcapError, match=r"shot_20240101123000\.png: frame number 20240101123.*give pattern$"):
        list_frames(tmp_path)


def test_corrupt_frames_are_one_line_errors_naming_the_file(tmp_path):
    p = tmp_path / "000000.tif"
    p.write_bytes(b"II*\x00" + b"\x00" * 20)
    with pytest.raises(LipcapError, match=rf"{p}: not a readable image"):
        read_frame(p)


def test_calibration_views_are_matched_by_frame_number_across_camera_names(tmp_path):
    from capture.calibrate import calibrate_folder
    from lipcap.board import parse_board
    from sample_rigs.boards import render_board_session
    from scenes import pair_rig as _pair_rig

    session = render_board_session(tmp_path / "s", views=6, board="charuco", width=640, height=512, supersample=1,
                                   jobs=1, progress=False, rig=_pair_rig())
    board = parse_board((session / "board.txt").read_text().strip())
    renamed = tmp_path / "renamed"
    for i, cam in enumerate(sorted(p.name for p in (session / "images").iterdir())):
        (renamed / cam).mkdir(parents=True)
        for p in (session / "images" / cam).glob("*.png"):
            shutil.copy(p, renamed / cam / f"cam{'AB'[i]}_{p.name}")  # camA_000000.png, camB_000000.png
    _, _, ref = calibrate_folder(session / "images", board, jobs=1, progress=False, min_views=4)
    dets, _, got = calibrate_folder(renamed, board, jobs=1, progress=False, min_views=4)
    assert {d.view for ds in dets.values() for d in ds} == {f"{i:06d}" for i in range(6)}
    assert got.rms_px == ref.rms_px
    for name, cam in ref.rig.cameras.items():
        assert np.array_equal(got.rig[name].K, cam.K) and np.array_equal(got.rig[name].R, cam.R)
        assert np.array_equal(got.rig[name].t, cam.t)


_NAME = st.text(st.sampled_from("ab_-.0123456789"), min_size=1, max_size=14)
_SUFFIX = st.sampled_from([".png", ".jpg", ".JPEG", ".tif", ".tiff", ".txt", ".mp4", ".mkv", ""])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(names=st.lists(st.tuples(_NAME, _SUFFIX, st.booleans()), max_size=6),
       pattern=st.none() | st.sampled_from(["{frame}.png", "cam_{frame:04d}.tif", "{camera}{frame}.jpg"]))
def test_any_folder_of_file_names_lists_frames_or_is_a_lipcap_error(tmp_path_factory, names, pattern):
    root = tmp_path_factory.mktemp("fuzz")
    cam = root / "cam"
    cam.mkdir()
    for stem, suffix, is_dir in names:
        p = cam / (stem + suffix)
        if stem in (".", "..") or p.exists():
            continue
        if is_dir:
            p.mkdir()
        else:
            p.write_bytes(b"\x89PNG junk")
    try:
        got = list_frames(cam, pattern=pattern)
    except LipcapError as e:
        assert "\n" not in str(e)
        return
    except ValueError as e:  # a pattern given for a camera that is a video: the parameter misused
        assert pattern is not None and str(e).startswith(f"pattern {pattern!r}: camera cam is a video")
        return
    assert all(isinstance(k, int) and k >= 0 for k in got) and list(got) == sorted(got)
    for v in got.values():
        assert (isinstance(v, Path) and v.parent == cam and v.is_file()) or isinstance(v, VideoFrame)
        if isinstance(v, Path):
            with pytest.raises(LipcapError):
                read_frame(v)  # every written file is junk


@settings(max_examples=80, deadline=None)
@given(pattern=st.text(st.sampled_from("{}:0123456789dxframecamera_./!s"), max_size=20))
def test_any_pattern_text_is_a_pattern_or_a_value_error_naming_it(pattern):
    try:
        rx = parse_pattern(pattern, "cam0")
    except ValueError as e:
        assert "\n" not in str(e) and str(e).startswith("pattern ")
        return
    assert rx.groups == 1


def _tiny_images():
    ok, png = cv2.imencode(".png", np.arange(64, dtype=np.uint8).reshape(8, 8))
    ok, tif = cv2.imencode(".tif", (np.arange(64, dtype=np.uint16) * 1000).reshape(8, 8))
    ok, jpg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    return {".png": png.tobytes(), ".tif": tif.tobytes(), ".jpg": jpg.tobytes()}


_TINY = _tiny_images()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(suffix=st.sampled_from(sorted(_TINY)), cut=st.integers(0, 400), flips=st.lists(st.integers(0, 400), max_size=4))
def test_any_damaged_image_reads_or_is_a_lipcap_error(tmp_path_factory, suffix, cut, flips):
    data = bytearray(_TINY[suffix][:cut] if cut < len(_TINY[suffix]) else _TINY[suffix])
    for i in flips:
        if i < len(data):
            data[i] ^= 0xFF
    p = tmp_path_factory.mktemp("img") / f"000000{suffix}"
    p.write_bytes(bytes(data))
    try:
        img = read_frame(p)
    except LipcapError as e:
        assert str(p) in str(e) and "\n" not in str(e)
        return
    assert img.dtype in (np.uint8, np.uint16) and (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cams=st.dictionaries(st.sampled_from(["camA", "camB", ".hid", "images"]),
                            st.lists(st.tuples(_NAME, st.sampled_from([".png", ".jpg", ".txt"])), max_size=4), max_size=3))
def test_any_board_folder_lists_camera_images_or_is_a_lipcap_error(tmp_path_factory, cams):
    from capture.detect import find_camera_images

    root = tmp_path_factory.mktemp("boards")
    for cam, files in cams.items():
        (root / cam).mkdir()
        for stem, suffix in files:
            if stem not in (".", ".."):
                (root / cam / (stem + suffix)).write_bytes(_TINY[".png"])
    try:
        got = find_camera_images(root)
    except LipcapError as e:
        assert "\n" not in str(e)
        return
    for imgs in got.values():
        assert imgs and all(p.is_file() for p in imgs)


def test_two_board_images_of_one_view_are_an_error_naming_both(tmp_path):
    from capture.detect import find_camera_images

    for cam, names in {"camA": ["camA_000001.png", "camA_1.jpg"], "camB": ["camB_000001.png"]}.items():
        (tmp_path / cam).mkdir()
        for n in names:
            _write(tmp_path / cam / n, np.zeros((8, 8), np.uint8))
    with pytest.raises(LipcapError) as e:
        find_camera_images(tmp_path)
    assert str(tmp_path / "camA" / "camA_000001.png") in str(e.value) and str(tmp_path / "camA" / "camA_1.jpg") in str(e.value)


def test_marker_detection_reads_colour_frames_from_a_video(tmp_path):
    from registration.take import detect_frame

    rgb = np.full((64, 80, 3), 200, np.uint8)
    cv2.circle(rgb, (40, 32), 4, (20, 40, 220), -1)  # a blue dot (RGB)
    png = tmp_path / "cam_000000.png"
    _write(png, rgb[..., ::-1])
    v = tmp_path / "cam.mp4"
    import imageio_ffmpeg

    wr = imageio_ffmpeg.write_frames(str(v), (80, 64), fps=25, macro_block_size=1, quality=None, codec="libx264rgb",
                                     pix_fmt_in="rgb24", pix_fmt_out="rgb24", output_params=["-crf", "0"])
    wr.send(None)
    wr.send(rgb)
    wr.close()
    a, b = detect_frame({"path": png}), detect_frame({"path": VideoFrame(v, 0)})
    assert np.array_equal(a["dots"], b["dots"]) and np.array_equal(a["contour"], b["contour"])
    assert len(a["dots"]) == 1 and np.allclose(a["dots"][0], (40, 32), atol=0.5)


def test_reconstruct_output_folder_elsewhere_gives_the_same_surfaces(take, tmp_path, capsys):
    out = tmp_path / "elsewhere" / "surfaces"
    assert main(["reconstruct", str(take), "--jobs", "1", "-o", str(out)]) == 0
    assert not (take / "elsewhere").exists()
    for f in (0, 1):
        va, fa, _ = read_ply_mesh(take / "surfaces" / f"{f:06d}.ply")
        vb, fb, _ = read_ply_mesh(out / f"{f:06d}.ply")
        assert np.array_equal(va, vb) and np.array_equal(fa, fb)


def test_calibration_refuses_a_camera_given_as_a_video_instead_of_leaving_it_out(tmp_path, capsys):
    for cam in ("camA", "camB"):
        (tmp_path / "boards" / cam).mkdir(parents=True)
        cv2.imwrite(str(tmp_path / "boards" / cam / "000000.png"), np.zeros((32, 32), np.uint8))
    (tmp_path / "boards" / "camC.mp4").write_bytes(b"\x00")
    assert main(["calibrate", str(tmp_path / "boards"), "--board", "chessboard:9x6:25", "-o", str(tmp_path / "r.yaml")]) == 1
    err = capsys.readouterr().err
    assert "camC.mp4" in err and "not video" in err and not (tmp_path / "r.yaml").exists()
