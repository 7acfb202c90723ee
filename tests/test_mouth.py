"""The mouth's opening in a colour camera (``capture.mouth``): the lips and the opening against drawn
truth, the outlier rule against a brute-force reference, and the check against a rendered take's truth."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from capture.mouth import MouthView, mouth_view, opening_outliers, pod_colour_camera, pseudo_hue, three_class_otsu
from capture.options import ReconstructOptions
from lipcap.rigfile import Camera

SKIN, LIP, INSIDE, DOT = (120, 150, 200), (110, 100, 190), (90, 110, 150), (200, 60, 40)  # BGR


def _painted_mouth(seed=0, gap=True):
    """A face patch with blue dots and two lips apart: the image, the lips and the opening drawn."""
    rng = np.random.default_rng(seed)
    im = np.zeros((240, 320, 3), np.uint8)
    cv2.circle(im, (160, 120), 150, SKIN, -1)
    for _ in range(12):
        cv2.circle(im, (int(rng.integers(40, 280)), int(rng.integers(20, 60))), 4, DOT, -1)
    mouth = np.zeros(im.shape[:2], np.uint8)
    cv2.ellipse(mouth, (160, 150), (70, 22), 0, 0, 360, 1, -1)
    opening = np.zeros_like(mouth)
    if gap:
        cv2.ellipse(opening, (160, 150), (52, 4), 0, 0, 360, 1, -1)
    lips = mouth.astype(bool) & ~opening.astype(bool)
    im[lips] = LIP
    im[opening.astype(bool)] = INSIDE
    noisy = im.astype(np.float32) + rng.normal(0, 2.0, im.shape)
    return np.clip(noisy, 0, 255).astype(np.uint8), lips, opening.astype(bool)


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_pseudo_hue_is_red_over_red_and_green():
    im = np.array([[[10, 30, 90], [0, 0, 0], [255, 255, 0]]], np.uint8)
    np.testing.assert_allclose(pseudo_hue(im), [[90 / 120, 0.0, 0.0]], rtol=1e-6)
    with pytest.raises(ValueError, match="colour image"):
        pseudo_hue(np.zeros((4, 4)))


def _between_class_variance(v, t1, t2):
    classes = [v[v <= t1], v[(v > t1) & (v <= t2)], v[v > t2]]
    return sum(len(c) * (c.mean() - v.mean()) ** 2 for c in classes if len(c)) / len(v)


def test_three_class_otsu_agrees_with_scikit_image():
    """Against scikit-image's threshold_multiotsu (3 classes, 256 bins) on mixtures of three normals:
    mostly the same bin centres, and where not (near ties of the histogram's criterion) thresholds as
    good by Otsu's criterion on the values themselves."""
    from skimage.filters import threshold_multiotsu

    rng = np.random.default_rng(11)
    same = 0
    for _ in range(100):
        v = np.concatenate([rng.normal(rng.uniform(0, 1), rng.uniform(0.01, 0.2), rng.integers(10, 3000))
                            for _ in range(3)])
        ours, ref = three_class_otsu(v), threshold_multiotsu(v, classes=3)
        same += np.allclose(ours, ref)
        assert _between_class_variance(v, *ours) >= _between_class_variance(v, *ref) * (1 - 1e-4)
    assert same >= 90, same
    with pytest.raises(ValueError, match="not all equal"):
        three_class_otsu(np.ones(10))


def test_mouth_view_finds_the_drawn_lips_and_the_opening_between_them():
    im, lips, opening = _painted_mouth()
    v = mouth_view(im)
    hue = lambda c: c[2] / (c[2] + c[1])  # noqa: E731
    assert max(hue(SKIN), hue(INSIDE)) < v.threshold < hue(LIP)
    assert _iou(v.lips, lips) > 0.95
    assert _iou(v.opening, opening) > 0.8, _iou(v.opening, opening)
    # a threshold given is used as it is
    assert mouth_view(im, lip_hue=0.6).threshold == 0.6
    # 16-bit images on the 8-bit scale give the same lips
    v16 = mouth_view(im.astype(np.uint16) * 257)
    assert _iou(v16.lips, v.lips) > 0.99 and _iou(v16.opening, v.opening) > 0.95


def _parted_lips(seed=0):
    """Two lips 4 px apart from corner to corner, never touching: only the closing (3 px) encloses the gap."""
    rng = np.random.default_rng(seed)
    im = np.zeros((200, 300, 3), np.uint8)
    cv2.circle(im, (150, 100), 140, SKIN, -1)
    mouth = np.zeros(im.shape[:2], np.uint8)
    cv2.ellipse(mouth, (150, 110), (70, 22), 0, 0, 360, 1, -1)
    gap = np.zeros(im.shape[:2], bool)
    gap[108:112] = True
    lips = mouth.astype(bool) & ~gap
    opening = gap & mouth.astype(bool)
    im[lips] = LIP
    im[gap & mouth.astype(bool)] = INSIDE
    noisy = im.astype(np.float32) + rng.normal(0, 2.0, im.shape)
    return np.clip(noisy, 0, 255).astype(np.uint8), lips, opening


def test_lips_that_only_the_closing_joins_enclose_their_opening():
    im, lips, opening = _parted_lips()
    v = mouth_view(im)
    assert _iou(v.lips, lips) > 0.95
    assert _iou(v.opening, opening) > 0.8, _iou(v.opening, opening)


def test_a_notch_in_the_lips_outer_edge_is_not_opening_and_skin_alone_has_no_lips():
    im, lips, _ = _painted_mouth(gap=False)
    notch = np.zeros(lips.shape, bool)
    notch[128:132, 157:163] = True  # a cupid's bow: skin cut into the upper lip's outer edge
    im[notch & lips] = SKIN
    v = mouth_view(im)
    assert not (v.opening & notch).any() and v.opening.sum() < 20
    for seed in range(3):  # a face of skin alone with a slit of the mouth's inside, and sensor noise
        rng = np.random.default_rng(seed)
        skin = np.zeros((240, 320, 3), np.uint8)
        cv2.circle(skin, (160, 120), 150, SKIN, -1)
        cv2.ellipse(skin, (160, 150), (52, 4), 0, 0, 360, INSIDE, -1)
        skin = np.clip(skin + rng.normal(0, 2.0, skin.shape), 0, 255).astype(np.uint8)
        assert mouth_view(skin) is None  # Otsu's upper class is the skin's own spread: not lips
        assert mouth_view(skin, lip_hue=0.6) is None  # nothing redder than a threshold given


def test_closed_lips_enclose_no_opening_and_no_lips_no_view():
    im, lips, _ = _painted_mouth(gap=False)
    v = mouth_view(im)
    assert _iou(v.lips, lips) > 0.95 and v.opening.sum() < 20
    assert mouth_view(np.zeros((64, 64, 3), np.uint8)) is None  # all background
    skin = np.zeros((64, 64, 3), np.uint8)
    skin[:] = SKIN
    assert mouth_view(skin, lip_hue=0.62) is None  # no pixel redder than the threshold


def _reference_outliers(uv, z, view, depth_mm, window_px):
    """The rule written out point by point: nearest pixel in the opening, exact bilinear hue below the
    threshold, and less than ``depth_mm`` behind the mean depth of the lip points within the window."""
    h, w = view.opening.shape
    px = np.rint(uv).astype(int)
    on_lip = np.array([0 <= x < w and 0 <= y < h and view.lips[y, x] for x, y in px])
    r = window_px // 2
    out, hue_at = [], []
    for i, (x, y) in enumerate(px):
        if not (0 <= x < w and 0 <= y < h) or not view.opening[y, x]:
            out.append(False)
            hue_at.append(np.nan)
            continue
        near = on_lip & (np.abs(px[:, 0] - x) <= r) & (np.abs(px[:, 1] - y) <= r)
        fx, fy = uv[i]
        x0, y0 = int(np.floor(fx)), int(np.floor(fy))
        ax, ay = fx - x0, fy - y0
        H = view.hue
        xa, ya = min(x0 + 1, w - 1), min(y0 + 1, h - 1)  # the border replicated, as OpenCV's remap here
        hv = ((1 - ax) * (1 - ay) * H[y0, x0] + ax * (1 - ay) * H[y0, xa] + (1 - ax) * ay * H[ya, x0]
              + ax * ay * H[ya, xa])
        hue_at.append(hv)
        out.append(bool(near.any()) and hv < view.threshold and z[i] - np.mean(z[near]) < depth_mm)
    return np.array(out), np.array(hue_at)


@pytest.mark.parametrize("n, mouth_x, dist", [
    (10000, 160, (0, 0, 0, 0, 0)),       # dense points: every window holds many lip points
    (700, 160, (0, 0, 0, 0, 0)),         # sparse: windows with one or two lip points
    (10000, 270, (0, 0, 0, 0, 0)),       # the lips cut by the image's right border: the box clipped there
    (10000, 250, (-0.3, 0.1, 0, 0, 0)),  # a strongly distorted lens, the mouth near the image's edge
])
def test_opening_outliers_match_the_rule_point_by_point(n, mouth_x, dist):
    rng = np.random.default_rng(5)
    f, cx, cy = 400.0, 160.0, 120.0
    cam = Camera(name="c", K=[[f, 0, cx], [0, f * 1.01, cy], [0, 0, 1]], dist=np.array(dist, float), R=np.eye(3),
                 t=np.zeros(3), size=(320, 240), kind="colour")
    lips = np.zeros((240, 320), bool)
    lips[100:116, mouth_x - 60:mouth_x + 60] = True
    lips[122:138, mouth_x - 60:mouth_x + 60] = True
    opening = np.zeros_like(lips)
    opening[116:122, mouth_x - 56:mouth_x + 56] = True
    hue = np.where(lips, 0.70, 0.56).astype(np.float32)
    view = MouthView(hue=hue, lips=lips, opening=opening, threshold=0.62)
    uv = np.column_stack([rng.uniform(mouth_x - 70, mouth_x + 70, n), rng.uniform(92, 146, n)])
    px = np.rint(uv).astype(int)
    seen = (px[:, 0] >= 0) & (px[:, 0] < 320)
    in_open = np.zeros(n, bool)
    in_open[seen] = opening[px[seen, 1], px[seen, 0]]
    # the lips' depth varies over the mouth (a slope, and the lower lip 3 mm behind the upper), so that
    # which lip points a window averages matters
    z = 500.0 + 0.08 * (uv[:, 0] - mouth_x) + np.where(uv[:, 1] > 119, 3.0, 0.0) + rng.normal(0, 0.3, n)
    kind = rng.random(n)
    deep = in_open & (kind < 0.3)
    front = in_open & (kind >= 0.3) & (kind < 0.45)
    z[deep] += rng.uniform(8, 30, deep.sum())  # the mouth's inside: kept
    z[front] -= rng.uniform(4, 12, front.sum())  # in front of the lips, in the air: dropped
    mid = in_open & (kind >= 0.45)
    z[mid] += rng.uniform(-2, 6, mid.sum())  # bridged at the lips' depth, some beyond the limit
    nxy = cam.undistort(uv)  # the rays through the (distorted) pixels
    X = np.column_stack([nxy * z[:, None], z])
    X[::97] = np.nan  # unmatched rows are never outliers
    got = opening_outliers(X, cam, view, depth_mm=3.0, window_px=9)
    ok = np.isfinite(X[:, 0])
    want, hue_at = _reference_outliers(uv[ok], z[ok], view, 3.0, 9)
    differ = got[ok] != want
    # OpenCV interpolates on a 1/32 px grid: only a hue at the threshold itself may fall the other way
    assert (np.abs(hue_at[differ] - view.threshold) < 0.01).all(), hue_at[differ]
    assert differ.sum() <= 5
    assert want.sum() > (15 if n < 1000 else 200) and (in_open[ok] & ~want).sum() > (15 if n < 1000 else 200)
    clear = front[ok] & (hue_at < view.threshold - 0.01)
    assert clear.sum() > (5 if n < 1000 else 50)
    assert got[ok][clear].all() or n < 1000  # in front of the lips: dropped wherever lips are near
    assert not got[~ok].any()
    assert not got[ok & deep].any()  # the inside of the mouth is never dropped


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_any_colour_image_gives_a_view_or_none_and_any_points_a_verdict(data):
    """Whatever a colour camera delivers (8 or 16 bit, flat, noise, saturated), the lips and the opening
    are disjoint masks of the image's size, and points anywhere (NaN, behind the camera) are judged."""
    h = data.draw(st.integers(8, 40))
    w = data.draw(st.integers(8, 40))
    dtype = data.draw(st.sampled_from([np.uint8, np.uint16]))
    top = np.iinfo(dtype).max
    kind = data.draw(st.sampled_from(["noise", "flat", "blocks"]))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    if kind == "noise":
        im = rng.integers(0, top, (h, w, 3), endpoint=True).astype(dtype)
    elif kind == "flat":
        im = np.full((h, w, 3), data.draw(st.integers(0, top)), dtype)
    else:
        im = np.kron(rng.integers(0, top, (h // 4 + 1, w // 4 + 1, 3), endpoint=True),
                     np.ones((4, 4, 1)))[:h, :w].astype(dtype)
    v = mouth_view(im, lip_hue=data.draw(st.sampled_from([None, 0.0, 0.5, 1.0])))
    if v is None:
        return
    assert v.lips.shape == v.opening.shape == (h, w) and not (v.lips & v.opening).any()
    cam = Camera(name="c", K=[[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]], dist=np.zeros(5), R=np.eye(3),
                 t=np.zeros(3), size=(w, h), kind="colour")
    X = rng.normal(0, 50, (200, 3))
    X[::7] = np.nan
    X[::11, 2] = -X[::11, 2] ** 2  # behind the camera
    out = opening_outliers(X, cam, v, depth_mm=3.0)
    assert out.shape == (200,) and not out[::7].any() and not out[::11].any()


def test_pod_colour_camera_is_the_nearest_colour_camera_and_only_its_own_pods():
    def cam(name, x, kind):
        return Camera(name=name, K=np.eye(3), dist=np.zeros(5), R=np.eye(3), t=[-x, 0.0, 0.0], size=(8, 8), kind=kind)

    class Rig:
        def __init__(self, cams):
            self.cams = {c.name: c for c in cams}
            self.cameras = list(self.cams)
            self.pairs = [("a0", "a1"), ("b0", "b1")]

        def __getitem__(self, k):
            return self.cams[k]

    ir = [cam("a0", -120, "ir"), cam("a1", -80, "ir"), cam("b0", 80, "ir"), cam("b1", 120, "ir")]
    rig = Rig(ir + [cam("ac", -100, "colour"), cam("bc", 100, "colour")])
    assert pod_colour_camera(rig, ("a0", "a1")) == "ac" and pod_colour_camera(rig, ("b0", "b1")) == "bc"
    one = Rig(ir + [cam("ac", -100, "colour")])  # the right pod has no colour camera of its own
    assert pod_colour_camera(one, ("a0", "a1")) == "ac" and pod_colour_camera(one, ("b0", "b1")) is None
    assert pod_colour_camera(Rig(ir), ("a0", "a1")) is None


# -- against a rendered take's truth ---------------------------------------------------------------


@pytest.fixture(scope="module")
def open_lips_take(tmp_path_factory):
    """Three full-size frames of a talker whose lips stand apart at frame 2 (seed 5; a take no option
    was chosen on): the lips' opening is matched at the lips' depth there without the check."""
    from sample_rigs.take import render_take

    root = tmp_path_factory.mktemp("mouth") / "take"
    render_take(root, seconds=3 / 60, width=1280, height=1024, seed=5, jobs=2, progress=False)
    return root


def _maps(root, depth, frame):
    from capture.reconstruct import seen_by_both
    from lipcap.rigfile import read_rig
    from lipcap.take import Take

    t = Take(root)
    rig = read_rig(t.truth.rig)
    out = []
    for a, b in rig.pairs:
        za, zb = np.load(t.truth.depth(a, frame)), np.load(t.truth.depth(b, frame))
        out.append((np.load(t.depth_map(depth, a, frame)), za, seen_by_both(za, rig[a], zb, rig[b])))
    return out


def test_the_check_of_a_disparity_map_is_the_rule_on_its_points(open_lips_take):
    """The fused pass over a rectified disparity map (numba) drops what the rule drops on the same
    points triangulated and carried into the rig frame by the rectification's own methods."""
    from capture.mouth import disparity_outliers
    from capture.reconstruct import match_pair, pair_setup, read_image
    from capture.triangulate import disparity_to_points
    from lipcap.frames import read_frame
    from lipcap.rigfile import read_rig
    from lipcap.take import Take

    t = Take(open_lips_take)
    rig = read_rig(t.truth.rig)
    pair = rig.pairs[0]
    colour = pod_colour_camera(rig, pair)
    assert colour == "left_colour"
    rect, d0, n = pair_setup(t.truth.rig, pair)
    L, R = (read_image(t.camera_dir(c) / "000002.png") for c in pair)
    disp = match_pair(L, R, rect, d0, n, options=ReconstructOptions(opening_depth_mm=None))[0]
    view = mouth_view(read_frame(t.camera_dir(colour) / "000002.png"))
    assert view is not None and view.opening.sum() > 100
    got = disparity_outliers(disp, rect, rig[colour], view, depth_mm=3.0)
    P = disparity_to_points(disp, rect).astype(np.float64)
    want = opening_outliers(rect.rect_to_rig(P.reshape(-1, 3)), rig[colour], view, depth_mm=3.0).reshape(disp.shape)
    assert want.sum() >= 20
    assert not (got & ~np.isfinite(disp)).any()
    # float32 points on one side, float64 on the other: a point at the rule's edges may differ
    assert (got != want).sum() <= max(2, 0.02 * want.sum()), ((got != want).sum(), want.sum())


def test_the_opening_check_drops_the_bridged_opening_and_little_else(open_lips_take):
    """Frame 2 with the check off and on, judged against the rendered truth."""
    from capture.reconstruct import reconstruct_take
    from lipcap.take import Take

    t = Take(open_lips_take)
    runs = {}
    for name, depth_mm in (("off", None), ("on", ReconstructOptions().opening_depth_mm)):
        o = ReconstructOptions(opening_depth_mm=depth_mm)
        reconstruct_take(open_lips_take, rig=t.truth.rig, options=o, frames=[2], jobs=1, save_depth=True,
                         progress=False, out=f"surfaces_{name}", depth_out=f"depth_{name}",
                         confidence_out=f"confidence_{name}")
        runs[name] = _maps(open_lips_take, f"depth_{name}", 2)
    err = {k: np.concatenate([(z - zt)[m & np.isfinite(z)] for z, zt, m in v]) for k, v in runs.items()}
    seen = sum(int(m.sum()) for _, _, m in runs["off"])
    gross = {k: int((np.abs(e) > 2).sum()) for k, e in err.items()}
    rms = {k: float(np.sqrt(np.mean(e**2))) for k, e in err.items()}
    assert gross["off"] >= 40, gross  # the opening is bridged without the check
    assert gross["on"] <= 0.6 * gross["off"], gross  # 149 -> 73
    assert rms["on"] < 0.5 * rms["off"], rms  # 0.626 -> 0.238 mm
    # what the check dropped was mostly millimetres off; the completeness it costs is small
    dropped = np.concatenate([((np.abs(z0 - zt) > 2)[np.isfinite(z0) & ~np.isfinite(z1)])
                              for (z0, zt, _), (z1, _, _) in zip(runs["off"], runs["on"])])
    assert dropped.size and dropped.mean() > 0.5, (dropped.size, dropped.mean())
    assert (len(err["off"]) - len(err["on"])) / seen < 0.001  # 0.95190 -> 0.95164
    rec = json.loads(t.surface_record(2, "surfaces_on").read_text())
    figs = [p["opening"] for p in rec["pairs"].values()]
    assert sorted(f["colour_camera"] for f in figs) == ["left_colour", "right_colour"]
    assert all(f["lips_found"] and f["opening_pixels"] > 0 for f in figs)
    assert sum(f["dropped"] for f in figs) == sum(p["rejected"]["opening"] for p in rec["pairs"].values()) > 0
    off = json.loads(t.surface_record(2, "surfaces_off").read_text())
    assert all(p["opening"] is None for p in off["pairs"].values())


# -- the check in the stage: its inputs, its errors --------------------------------------------------


@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    """Three small frames (320 x 256), the colour cameras with them, the take's rig the true one."""
    import shutil

    from sample_rigs.take import render_take

    root = tmp_path_factory.mktemp("mouth_small") / "take"
    render_take(root, seconds=3 / 60, width=320, height=256, seed=5, jobs=1, progress=False)
    shutil.copy2(root / "truth" / "rig.yaml", root / "rig.yaml")
    return root


def _copy_without_truth(src, dst):
    import shutil

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("truth"))  # modification times kept
    return dst


def test_a_changed_colour_image_redoes_its_frame_only_when_the_check_reads_it(small_take, tmp_path):
    import shutil

    from capture.reconstruct import reconstruct_take

    take = _copy_without_truth(small_take, tmp_path / "take")
    on, off = ReconstructOptions(), ReconstructOptions(opening_depth_mm=None)
    kw = {"jobs": 1, "progress": False}
    assert reconstruct_take(take, options=on, **kw)["redone"] == {"new": 3}
    assert reconstruct_take(take, options=off, out="surfaces_off", **kw)["redone"] == {"new": 3}
    shutil.copy(take / "images" / "left_colour" / "000002.png", take / "images" / "left_colour" / "000001.png")
    s = reconstruct_take(take, options=on, **kw)
    assert s["done"] == [1] and s["redone"] == {"inputs": 1}
    assert reconstruct_take(take, options=off, out="surfaces_off", **kw)["done"] == []  # colour not read: kept
    rec = json.loads((take / "surfaces" / "000001.json").read_text())
    assert set(rec["key"]["inputs"]["images"]) == {"left_ir0", "left_ir1", "left_colour",
                                                  "right_ir0", "right_ir1", "right_colour"}


def test_a_missing_or_wrong_colour_frame_is_a_one_line_error_and_a_take_without_colour_runs_unchecked(
        small_take, tmp_path, capsys):
    import shutil

    import cv2

    from capture.reconstruct import reconstruct_take
    from lipcap.cli import main

    take = _copy_without_truth(small_take, tmp_path / "take")
    (take / "images" / "right_colour" / "000001.png").unlink()
    assert main(["reconstruct", str(take), "--jobs", "1", "--frames", "1:2"]) != 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "frame 1 failed" in err and "right_colour/000001.png: image missing" in err.splitlines()[0], err
    assert not (take / "surfaces" / "000001.ply").exists()
    small = cv2.resize(cv2.imread(str(take / "images" / "right_colour" / "000000.png")), (64, 48))
    cv2.imwrite(str(take / "images" / "right_colour" / "000001.png"), small)
    assert main(["reconstruct", str(take), "--jobs", "1", "--frames", "1:2"]) != 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and "64x48" in err.splitlines()[0] and "rig.yaml" in err.splitlines()[0], err
    # a take that has no colour images: reconstructed, the check not run
    shutil.rmtree(take / "images" / "left_colour")
    shutil.rmtree(take / "images" / "right_colour")
    s = reconstruct_take(take, jobs=1, progress=False, frames=[0])
    assert s["done"] == [0]
    rec = json.loads((take / "surfaces" / "000000.json").read_text())
    assert all(p["opening"] is None for p in rec["pairs"].values())


def test_the_check_is_wired_as_its_options_say(small_take, tmp_path):
    """The key lists the colour images only while the check runs (also when the take's frames are
    listed by frame_key itself), frames are those of the paired cameras, sgbm is never checked, and a
    threshold given is the one used."""
    import shutil

    from capture.reconstruct import frame_key, reconstruct_take
    from lipcap.rigfile import read_rig

    take = _copy_without_truth(small_take, tmp_path / "take")
    rig = read_rig(take / "rig.yaml")
    on, off = ReconstructOptions(), ReconstructOptions(opening_depth_mm=None)
    assert {"left_colour", "right_colour"} <= set(frame_key(take, rig, 0, on.to_dict())["inputs"]["images"])
    assert not {"left_colour", "right_colour"} & set(frame_key(take, rig, 0, off.to_dict())["inputs"]["images"])
    assert not ReconstructOptions(method="sgbm").checks_opening() and on.checks_opening()
    # a colour camera with a frame the IR cameras lack: not a frame of the take
    shutil.copy(take / "images" / "left_colour" / "000002.png", take / "images" / "left_colour" / "000003.png")
    s = reconstruct_take(take, options=on.with_values({"opening_lip_hue": 0.6}), jobs=1, progress=False)
    assert s["done"] == [0, 1, 2] and s["failures"] == [], s["failures"]
    rec = json.loads((take / "surfaces" / "000002.json").read_text())
    assert {p["opening"]["lip_hue_threshold"] for p in rec["pairs"].values()} == {0.6}
    reconstruct_take(take, options=ReconstructOptions(method="sgbm"), jobs=1, progress=False, out="sgbm", frames=[0])
    rec = json.loads((take / "sgbm" / "000000.json").read_text())
    assert all(p["opening"] is None for p in rec["pairs"].values())


def test_the_bench_runs_the_check(small_take, tmp_path):
    """``lipcap bench reconstruct``'s timed runs read the colour cameras and check the opening."""
    import shutil

    from capture.bench import _time_frames

    take = tmp_path / "take"
    shutil.copytree(small_take, take)  # the bench judges against truth/: kept here
    _time_frames(take, [0, 1], {"prod": (ReconstructOptions(), "bench_s", "bench_d", True)})
    rec = json.loads((take / "bench_s" / "000001.json").read_text())
    figs = [p["opening"] for p in rec["pairs"].values()]
    assert all(f is not None and f["colour_camera"].endswith("_colour") for f in figs), figs
