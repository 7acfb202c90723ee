"""Offscreen rendering of mesh sequences, checked against the geometry that was drawn and an independent video reader."""

import numpy as np
import pytest

from lipcap.meshseq import Sentence, write_mesh_sequence
from lipcap.phones import Phone
from viewer.backend import has_display, offscreen_backend
from viewer.bench import talking_cap

# rendering needs Mesa's EGL or OSMesa (or a screen); without them `lipcap view` says so in one line
pytestmark = pytest.mark.skipif(
    not has_display() and offscreen_backend() is None, reason="no OpenGL library for offscreen rendering (libEGL or libOSMesa)"
)

SIZE = (320, 240)
N = 24


def _talker_pair(path):
    """A closed and an open frame of one talker, head still: the synthetic talker with its known
    head motion removed when it is available, else the benchmark's talking cap (no head motion)."""
    try:
        from sample_rigs.speech import generate  # noqa: PLC0415
    except ImportError:
        generate = None
    if generate is not None:
        from scipy.spatial.transform import Rotation

        from lipcap.meshseq import MeshSequence

        src = MeshSequence(generate(path.with_name("talker_src"), seconds=1.0, seed=3, progress=False))
        ap = np.asarray(src.extra("aperture_mm"), float).ravel()
        pick = [int(np.argmin(ap)), int(np.argmax(ap))]
        pose = np.asarray(src.extra("head_pose"), float)[pick]
        V = np.asarray(src.vertices[pick], float)
        # stored vertices are R @ x_face + t (the generator's ground truth): back to the face frame
        still = np.stack([(V[k] - pose[k, 3:]) @ Rotation.from_rotvec(pose[k, :3]).as_matrix() for k in range(2)])
        return write_mesh_sequence(path, still, src.faces, src.groups, extras={"aperture_mm": ap[pick].astype(np.float32)})
    v, f, g, ap = talking_cap(N)
    pick = [int(np.argmin(ap)), int(np.argmax(ap))]
    return write_mesh_sequence(path, v[pick], f, g, extras={"aperture_mm": ap[pick]})


@pytest.fixture(scope="module")
def cap(tmp_path_factory):
    v, f, g, ap = talking_cap(N)
    half = N / 60.0 / 2
    sent = [Sentence("s1", 0, N, "pa", [Phone(0.0, half, "p"), Phone(half, N / 60.0, "aa")])]
    p = write_mesh_sequence(tmp_path_factory.mktemp("cap") / "cap", v, f, g, sentences=sent, extras={"aperture_mm": ap})
    return p, v, f, g, ap


def _scene(paths, **kw):
    from viewer.scene import Scene
    from viewer.timeline import open_sequences

    return Scene(open_sequences(paths), window_size=kw.pop("window_size", SIZE), **kw)


def _project(scene, panel, points):
    """Pixel (col, row) of world points in a panel, rows from the top, by VTK's own camera transform."""
    from vtkmodules.vtkRenderingCore import vtkCoordinate

    ren = scene.plotter.renderers[panel]
    c = vtkCoordinate()
    c.SetCoordinateSystemToWorld()
    h = scene.plotter.ren_win.GetSize()[1]
    out = []
    for p in np.asarray(points, float):
        c.SetValue(*p)
        x, y = c.GetComputedDoubleDisplayValue(ren)
        out.append((x, h - 1 - y))
    return np.array(out)


def _box(px, pad, shape):
    c0, r0 = np.floor(px.min(0) - pad).astype(int)
    c1, r1 = np.ceil(px.max(0) + pad).astype(int)
    return slice(max(r0, 0), min(r1, shape[0])), slice(max(c0, 0), min(c1, shape[1]))


def test_mouth_pixels_change_between_open_and_closed_frames_and_forehead_does_not(tmp_path):
    seq_path = _talker_pair(tmp_path / "talker")
    from lipcap.meshseq import MeshSequence

    seq = MeshSequence(seq_path)
    ap = np.asarray(seq.extra("aperture_mm"), float).ravel()
    closed, opened = int(np.argmin(ap)), int(np.argmax(ap))
    assert ap[opened] - ap[closed] > 3.0, "the test sequence must open its lips"
    up = seq.group("upper_face")
    assert np.abs(seq.vertices[opened][up] - seq.vertices[closed][up]).max() < 1.0, "and keep the upper face still"
    with _scene([seq_path], text=False) as sc:
        img_closed = sc.image(closed).astype(int)
        img_open = sc.image(opened).astype(int)
        inner = seq.group("inner_lips")
        mouth = _project(sc, 0, np.concatenate([seq.vertices[closed][inner], seq.vertices[opened][inner]]))
        upper = seq.group("upper_face")
        V = np.asarray(seq.vertices[closed])
        y = V[upper, 1]
        top = upper[y > np.percentile(y, 70)]  # the forehead: the top of the upper face
        forehead = _project(sc, 0, V[top])
    diff = np.abs(img_open - img_closed).sum(-1)
    m = diff[_box(mouth, 2, diff.shape)]
    f = diff[_box(forehead, -3, diff.shape)]
    assert f.size > 100 and m.size > 50
    # the open mouth shows the background through the lips: many pixels change by a lot
    assert (m > 60).mean() > 0.15, (m > 60).mean()
    # the forehead did not move (the generator keeps it rigid up to sub-mm motion): at most shading noise
    assert np.mean(f) < 2.0 and (f > 30).mean() < 0.01, (np.mean(f), (f > 30).mean())


def test_saved_video_has_the_frame_count_rate_and_size_read_back_by_opencv(cap, tmp_path):
    import cv2

    from viewer.offscreen import write_video

    p, v, *_ = cap
    out = tmp_path / "out.mp4"
    with _scene([p]) as sc:
        write_video(sc, out, progress=False, crf=10)
        ref = [sc.image(i) for i in (0, 7, N - 1)]
    vc = cv2.VideoCapture(str(out))
    assert vc.isOpened()
    assert vc.get(cv2.CAP_PROP_FPS) == pytest.approx(60.0, abs=1e-3)
    assert (int(vc.get(cv2.CAP_PROP_FRAME_WIDTH)), int(vc.get(cv2.CAP_PROP_FRAME_HEIGHT))) == SIZE
    frames = []
    while True:
        ok, fr = vc.read()
        if not ok:
            break
        frames.append(fr[:, :, ::-1])
    assert len(frames) == N
    # decoded frames are the rendered ones, upright and in order (H.264 at crf 10: small loss)
    for i, r in zip((0, 7, N - 1), ref):
        err = np.abs(frames[i].astype(int) - r.astype(int)).mean()
        assert err < 3.0, (i, err)
    assert np.abs(frames[7].astype(int) - ref[0].astype(int)).mean() > np.abs(frames[0].astype(int) - ref[0].astype(int)).mean()


def test_saved_video_reads_back_with_imageio_ffmpeg(cap, tmp_path):
    import imageio_ffmpeg

    from viewer.offscreen import write_video

    p, *_ = cap
    out = tmp_path / "out.mkv"
    with _scene([p], window_size=(160, 120)) as sc:
        write_video(sc, out, frames=np.arange(0, N, 2), progress=False)
    gen = imageio_ffmpeg.read_frames(str(out))
    meta = next(gen)
    n = sum(1 for _ in gen)
    assert meta["size"] == (160, 120) and meta["fps"] == pytest.approx(60.0)
    assert n == N // 2


def test_side_by_side_panels_show_the_same_frame_index(cap):
    p, v, f, g, ap = cap
    opened, closed = int(np.argmax(ap)), int(np.argmin(ap))
    changed = lambda a, b: int((np.abs(a - b).sum(-1) > 30).sum())  # noqa: E731 - pixels that clearly differ
    with _scene([p, p]) as sc:
        w = sc.window_size[0] // 2
        img = {}
        for i in (opened, closed, 7):
            img[i] = sc.image(i).astype(int)
            assert changed(img[i][:, :w], img[i][:, w:]) <= 2, i
    # the halves would differ if the panels were a frame apart: open and closed mouths do
    assert changed(img[opened][:, :w], img[closed][:, w:]) > 30


def test_shorter_sequence_holds_its_last_frame_and_is_marked_ended(cap, tmp_path):
    p, v, f, g, ap = cap
    short = write_mesh_sequence(tmp_path / "short", v[:10], f, g)
    with _scene([p, short]) as sc:
        assert sc.n_frames == N
        sc.set_frame(N - 1)
        np.testing.assert_array_equal(np.asarray(sc.meshes[1].points), v[9])
        np.testing.assert_array_equal(np.asarray(sc.meshes[0].points), v[N - 1])
        assert sc.timeline.info(1, N - 1).ended and not sc.timeline.info(0, N - 1).ended


def test_error_map_is_zero_for_a_sequence_compared_with_itself_and_exact_for_a_known_offset(cap, tmp_path):
    p, v, f, g, ap = cap
    shift = np.array([0.6, -0.8, 0.0], np.float32)  # 1.0 mm
    moved = write_mesh_sequence(tmp_path / "moved", v + shift, f, g)
    with _scene([p, p], error=True) as sc:
        for i in (0, 11, N - 1):
            sc.set_frame(i)
            assert np.abs(sc.meshes[1].point_data["error_mm"]).max() == 0.0
        assert sc.error_max_mm == pytest.approx(0.1)  # the scale's floor: nothing to show
    with _scene([p, moved], error=True) as sc:
        sc.set_frame(5)
        np.testing.assert_allclose(sc.meshes[1].point_data["error_mm"], 1.0, atol=1e-5)
        assert sc.error_max_mm == pytest.approx(1.0, abs=1e-5)


def test_gif_keeps_the_sequence_duration_and_png_sheet_tiles_frames(cap, tmp_path):
    from PIL import Image

    from viewer.offscreen import write_contact_sheet, write_gif, write_png

    p, *_ = cap
    with _scene([p], window_size=(96, 72)) as sc:
        write_gif(sc, tmp_path / "a.gif", progress=False)
        write_contact_sheet(sc, tmp_path / "s.png", frames=[0, 5, 10, 15, 20], columns=3, progress=False)
        write_png(sc, tmp_path / "f.png", frame=4)
        one = sc.image(4)
    im = Image.open(tmp_path / "a.gif")
    total = 0
    for k in range(im.n_frames):
        im.seek(k)
        total += im.info["duration"]
    assert im.n_frames == N // 2  # 60 Hz kept every second frame (GIF delays are centiseconds)
    assert total == pytest.approx(1000 * N / 60.0, abs=10)
    sheet = np.asarray(Image.open(tmp_path / "s.png").convert("RGB"))
    assert sheet.shape == (2 * 72, 3 * 96, 3)
    single = np.asarray(Image.open(tmp_path / "f.png").convert("RGB"))
    np.testing.assert_array_equal(single, one)


def test_html_export_embeds_the_video_and_phone_captions(cap, tmp_path):
    import base64
    import re

    import imageio_ffmpeg

    from viewer.offscreen import write_html

    p, *_ = cap
    out = tmp_path / "v.html"
    with _scene([p], window_size=(96, 72)) as sc:
        write_html(sc, out, progress=False)
    page = out.read_text()
    video = base64.b64decode(re.search(r'src="data:video/mp4;base64,([^"]+)"', page).group(1))
    (tmp_path / "back.mp4").write_bytes(video)
    n, secs = imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "back.mp4"))
    assert n == N
    vtt = base64.b64decode(re.search(r'src="data:text/vtt;base64,([^"]+)"', page).group(1)).decode()
    # the phones of the sequence (/p/ for the first half, /aa/ for the second) as timed captions
    assert vtt.startswith("WEBVTT")
    assert "00:00:00.000 --> 00:00:00.200\ns1  /p/" in vtt and "00:00:00.200 --> 00:00:00.400\ns1  /aa/" in vtt
