"""The IR realism effects (sample_rigs.realism), each against an independent expectation.

Scenes are planes facing a camera at 320 x 256 (or a plain pinhole camera):
the depth is constant, so a per-pixel blur has one sigma and the expected
images follow from SciPy filters and the camera's projection.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import ndimage

from lipcap.cli import main
from lipcap.errors import LipcapError
from lipcap.rigfile import Camera
from sample_rigs.realism import Realism, ambient_field, camera_gain, shutter_vertices, subframe_times
from sample_rigs.render import make_scene, render_ir
from sample_rigs.rig import default_rig
from sample_rigs.sensor import Sensor


@pytest.fixture(scope="module")
def rig():
    return default_rig(320, 256)


def plane(cam, z0, *, x=(-400.0, 400.0), y=(-400.0, 400.0), n=25):
    """A grid plane perpendicular to ``cam``'s axis at depth ``z0``: rig vertices, faces, camera-frame x."""
    xs, ys = np.meshgrid(np.linspace(*x, n), np.linspace(*y, n))
    xc = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z0)], 1)
    V = (xc - cam.t) @ cam.R
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    F = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int32)
    return V, F, xc[:, 0]


def _lips_right_half(xcam):
    """The lips' group: the plane's vertices right of its centre (camera x > 0)."""
    return (xcam > 0).astype(np.float64)


def _contrast(img, sel):
    v = img[sel]
    return float(v.std() / v.mean())


def test_subsurface_blur_matches_delta_plus_gaussian_profile_and_lowers_contrast_more_on_lips(rig):
    cams, projectors = rig
    cam = cams["left_ir0"]
    z0 = 500.0
    V, F, xc = plane(cam, z0)
    lips = _lips_right_half(xc)
    r = Realism.only("subsurface")
    base = dataclasses.replace(r, skin_scatter_fraction=0.0, lips_scatter_fraction=0.0)
    # exposure below saturation: the blur acts before the clip to full scale
    clean, depth = render_ir(cam, V, F, projectors.values(), realism=base, lip_weight=lips, exposure=0.4)
    real, _ = render_ir(cam, V, F, projectors.values(), realism=r, lip_weight=lips, exposure=0.4)
    assert clean.max() < 0.9
    assert np.isfinite(depth).all() and np.allclose(depth, z0, atol=1e-3)
    # the image x of the plane's x = 0 line (where skin meets lips) and a margin of 4 sigma
    u0 = float(cam.project((np.array([[0.0, 0.0, z0]]) - cam.t) @ cam.R)[0, 0])
    sig_skin = r.skin_scatter_mm * cam.K[0, 0] / z0
    sig_lips = r.lips_scatter_mm * cam.K[0, 0] / z0
    uu = np.arange(cam.size[0])[None, :].repeat(cam.size[1], 0)
    vv = np.arange(cam.size[1])[:, None].repeat(cam.size[0], 1)
    inner = (vv > 20) & (vv < cam.size[1] - 20)
    skin = inner & (uu > 20) & (uu < u0 - 4 * sig_lips - 3)
    spacing = 800.0 / 24 * cam.K[0, 0] / z0  # px between grid vertices: the lip weight ramps over one cell
    lip = inner & (uu > u0 + spacing + 4 * sig_lips + 3) & (uu < cam.size[0] - 20)
    assert skin.sum() > 2000 and lip.sum() > 2000
    for sel, sig, frac in ((skin, sig_skin, r.skin_scatter_fraction), (lip, sig_lips, r.lips_scatter_fraction)):
        expect = (1 - frac) * clean + frac * ndimage.gaussian_filter(clean.astype(np.float64), sig, mode="nearest")
        assert np.abs(real[sel] - expect[sel]).max() <= 2e-3 * clean[sel].max()
        assert np.abs(clean[sel] - expect[sel]).max() > 0.05 * clean[sel].max()  # the blur is no small change
    c_skin, c_lip = _contrast(real, skin) / _contrast(clean, skin), _contrast(real, lip) / _contrast(clean, lip)
    assert c_skin < 0.97 and c_lip < c_skin - 0.03


def test_motion_blur_spreads_a_moving_edge_over_the_projected_shutter_motion():
    # a pinhole camera without distortion; the plane's left edge is a vertical image line moving
    # along image x; only the uniform IR ambient lights it (no speckle), so the row mean is the coverage
    cam = Camera("c", np.array([[400.0, 0, 99.5], [0, 400.0, 23.5], [0, 0, 1]]), np.zeros(5), np.eye(3), np.zeros(3),
                 (200, 48), "ir")
    z0, d = 500.0, 40.0  # mm per frame along camera x
    V, F, _ = plane(cam, z0, x=(0.0, 600.0), y=(-300.0, 300.0), n=5)
    step = np.array([d, 0.0, 0.0])
    r = dataclasses.replace(Realism.only("motion_blur"), subframe_px=0.4, max_subframes=41)
    subs = shutter_vertices(V, V - step, V + step, [cam], r)
    assert len(subs) % 2 == 1 and subs[len(subs) // 2] is V
    assert len(subs) >= 15
    blurred, depth = render_ir(cam, V, F, (), realism=r, subframes=[(v, None) for v in subs], supersample=2)
    sharp, depth0 = render_ir(cam, V, F, (), supersample=2)
    assert np.array_equal(depth, depth0, equal_nan=True)  # the truth is the frame's instant
    shutter_px = r.shutter_ms * 1e-3 * 60 * d * cam.K[0, 0] / z0  # projected motion over the shutter
    spreads = []
    for img in (sharp, blurred):
        cover = img[4:-4].mean(0) / img[4:-4, -20:].mean()
        edge = np.diff(np.r_[0.0, cover])  # distribution of the edge's position over the shutter
        u = np.arange(len(edge))
        m = (edge * u).sum() / edge.sum()
        spreads.append((edge * (u - m) ** 2).sum() / edge.sum())
        assert abs(m - (cam.K[0, 2] + 0.5)) < 0.3  # the edge stays centred on its frame-time position
    extent = np.sqrt(12 * (spreads[1] - spreads[0]))  # a box of length L has variance L^2 / 12
    assert extent == pytest.approx(shutter_px, rel=0.05)


def test_subframe_count_follows_the_motion_and_is_odd_with_the_frame_instant_in_the_middle():
    r = dataclasses.replace(Realism(), subframe_px=1.0, max_subframes=9)
    assert list(subframe_times(0.0, r)) == [0.0]
    span = r.shutter_ms * 1e-3 * 60
    for px, n in ((0.5, 3), (1.0, 3), (2.5, 5), (4.0, 5), (5.5, 7), (7.9, 9), (100.0, 9)):
        t = subframe_times(px, r)
        assert len(t) == n and t[n // 2] == 0.0
        assert np.allclose(np.diff(t), span / n) and t[0] == pytest.approx(-span / 2 + span / n / 2)


def test_specular_lobe_appears_only_on_the_lips(rig):
    cams, projectors = rig
    cam = cams["left_ir0"]
    V, F, xc = plane(cam, 500.0)
    lips = _lips_right_half(xc)
    r = dataclasses.replace(Realism.only("specular"), specular_strength=0.5)
    clean, _ = render_ir(cam, V, F, projectors.values(), realism=Realism.off())
    real, _ = render_ir(cam, V, F, projectors.values(), realism=r, lip_weight=lips)
    # lip weight per pixel (an independent projection of the lips' vertices: x_cam > 0 is the right half)
    u0 = float(cam.project((np.array([[0.0, 0.0, 500.0]]) - cam.t) @ cam.R)[0, 0])
    spacing = 800.0 / 24 * cam.K[0, 0] / 500  # px between grid vertices: weights ramp over one cell
    diff = real.astype(np.float64) - clean
    uu = np.arange(cam.size[0])[None, :].repeat(cam.size[1], 0)
    assert np.all(diff[uu < u0 - spacing - 2] == 0)
    on_lips = diff[uu > u0 + 2]
    assert (on_lips >= 0).all() and (on_lips > 1e-3).mean() > 0.2
    # Blinn-Phong: the lobe is strongest where the half vector meets the normal (the mirror point)
    assert diff.max() > 0.05 * r.specular_strength


def test_pair_mean_intensity_ratio_equals_the_gain_ratio(rig):
    cams, projectors = rig
    cam = cams["left_ir0"]
    V, F, _ = plane(cam, 500.0)
    r = dataclasses.replace(Realism.only("gain_mismatch"), offset_spread=0.0)
    clean, _ = render_ir(cam, V, F, projectors.values())
    imgs = [render_ir(cam, V, F, projectors.values(), realism=r, realism_seed=(3, i))[0] for i in (0, 1)]
    g0, g1 = camera_gain(r, (3,), 0)[0], camera_gain(r, (3,), 1)[0]
    assert g0 != g1
    assert imgs[0].mean() / imgs[1].mean() == pytest.approx(g0 / g1, rel=1e-4)
    assert imgs[0].mean() / clean.mean() == pytest.approx(g0, rel=1e-4)
    gains = np.array([camera_gain(Realism(), (s,), c) for s in range(40) for c in range(4)])
    assert np.all(np.abs(gains[:, 0] - 1) <= Realism().gain_spread) and gains[:, 0].std() > Realism().gain_spread / 3
    assert np.all(np.abs(gains[:, 1]) <= Realism().offset_spread)


def test_black_level_shifts_the_pair_by_the_drawn_offset(rig):
    cams, projectors = rig
    cam = cams["left_ir0"]
    V, F, _ = plane(cam, 500.0)
    r = dataclasses.replace(Realism.only("gain_mismatch"), gain_spread=0.0, offset_spread=0.02)
    s = Sensor(noise=False, blur_sigma_px=0.0, vignetting=0.0, bits=16)
    clean = render_ir(cam, V, F, projectors.values(), sensor=s)[0].astype(np.float64) / 65535
    img = render_ir(cam, V, F, projectors.values(), sensor=s, realism=r, realism_seed=(5, 2))[0].astype(np.float64) / 65535
    sel = (clean > 0.05) & (clean < 0.9)
    assert np.median(img[sel] - clean[sel]) == pytest.approx(camera_gain(r, (5,), 2)[1], abs=2 / 65535)


def test_ambient_raises_the_dark_background_by_its_level_with_shot_noise(rig):
    cams, _ = rig
    cam = cams["left_ir0"]
    V, F, _ = plane(cam, 500.0, x=(5000.0, 5100.0), n=3)  # far outside the view: all background
    level = 0.05
    r = dataclasses.replace(Realism.only("ambient"), ambient_level=level, ambient_variation=0.0)
    s = Sensor(noise=True, blur_sigma_px=0.0, vignetting=0.0, bits=16)
    dark = render_ir(cam, V, F, (), sensor=s, rng=np.random.default_rng(1))[0].astype(np.float64) / 65535
    lit = render_ir(cam, V, F, (), sensor=s, rng=np.random.default_rng(1), realism=r)[0].astype(np.float64) / 65535
    # the dark image is read noise clipped at zero (its mean a little above 0); the lit one is unclipped
    assert dark.mean() < 3e-4
    assert lit.mean() == pytest.approx(level, abs=1e-4)
    # shot noise of the ambient electrons (Poisson: variance = mean) on top of the read noise
    expect_var = (level * s.full_well_e + s.read_noise_e ** 2) / s.full_well_e ** 2
    assert lit.var() == pytest.approx(expect_var, rel=0.1)
    # with its spatial variation the field still averages to the level over the image
    f = ambient_field(cam.size[::-1], Realism(), (0, 1))
    assert f.mean() == pytest.approx(Realism().ambient_level, rel=1e-5)
    assert np.ptp(f) == pytest.approx(2 * Realism().ambient_level * Realism().ambient_variation, rel=0.01)
    assert np.abs(np.diff(f, axis=1)).max() < 1e-3  # smooth


def test_each_effect_off_or_at_zero_strength_gives_the_clean_render_bit_for_bit(rig):
    cams, projectors = rig
    cam = cams["left_ir1"]
    V, F, xc = plane(cam, 480.0, x=(-60.0, 60.0), y=(-50.0, 50.0), n=9)
    lips = _lips_right_half(xc)

    def draw(**kw):
        return render_ir(cam, V, F, projectors.values(), sensor=Sensor(), rng=np.random.default_rng(4), **kw)[0]

    clean = draw()
    assert np.array_equal(draw(realism=Realism.off(), lip_weight=lips), clean)
    zero = Realism(skin_scatter_fraction=0.0, lips_scatter_fraction=0.0, specular_strength=0.0, gain_spread=0.0,
                   offset_spread=0.0, ambient_level=0.0)
    assert np.array_equal(draw(realism=zero, lip_weight=lips, subframes=[(V, None)]), clean)
    for e in Realism.EFFECTS:
        one = dataclasses.replace(zero, **{x: x == e for x in Realism.EFFECTS})
        assert np.array_equal(draw(realism=one, lip_weight=lips), clean), e
    # and each at its default does change the image
    for e in ("subsurface", "specular", "gain_mismatch", "ambient"):
        assert not np.array_equal(draw(realism=Realism.only(e), lip_weight=lips, realism_seed=(0, 1)), clean), e


def test_realism_settings_are_checked_and_parsed_from_key_value():
    r = Realism().with_overrides(["motion_blur=off", "shutter_ms=2", "skin-scatter-mm=0.6", "max_subframes=5"])
    assert (r.motion_blur, r.shutter_ms, r.skin_scatter_mm, r.max_subframes) == (False, 2.0, 0.6, 5)
    assert Realism.from_dict(r.to_dict()) == r
    assert not Realism.off().any and Realism().any
    for bad in (["bogus=1"], ["shutter_ms"], ["shutter_ms=fast"], ["specular=maybe"], ["shutter_ms=-1"],
                ["lips_scatter_fraction=1.5"], ["max_subframes=0"], ["gain_spread=nan"]):
        with pytest.raises((ValueError, TypeError)):
            Realism().with_overrides(bad)
    with pytest.raises(TypeError, match="subsurface"):
        Realism(subsurface=1)
    with pytest.raises(ValueError, match="newer"):
        Realism.from_dict({**Realism().to_dict(), "newer": 1})


@settings(max_examples=40, deadline=None)
@given(st.lists(st.text(max_size=30), max_size=3))
def test_any_realism_argument_gives_settings_or_a_value_error(items):
    try:
        r = Realism().with_overrides(items)
    except (ValueError, TypeError):
        return
    assert isinstance(r, Realism)


def test_cli_rejects_bad_realism_as_usage_error(tmp_path, capsys):
    for bad in ("bogus=1", "shutter_ms=fast", "skin_scatter_fraction=2"):
        assert main(["rig", "render", "--seconds", "0.017", "--out", str(tmp_path / "t"), "--realism", bad]) == 2
        err = capsys.readouterr().err
        assert "--realism" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "t").exists()


def test_take_records_realism_and_a_changed_effect_is_not_resumed(tmp_path):
    from lipcap.atomic import load_json
    from sample_rigs.take import render_take

    out = tmp_path / "take"
    kw = dict(seconds=1 / 60, width=48, height=40, seed=1, n_markers=0, jobs=1, progress=False)
    render_take(out, realism=Realism.only("ambient"), **kw)
    assert load_json(out / "take.json")["realism"] == Realism.only("ambient").to_dict()
    with pytest.raises(LipcapError, match="realism"):
        render_take(out, realism=Realism(), **kw)


def test_subsurface_sigma_shrinks_with_the_square_root_of_foreshortening():
    from sample_rigs.realism import subsurface_blur

    cam = Camera("c", np.array([[300.0, 0, 31.5], [0, 300.0, 31.5], [0, 0, 1]]), np.zeros(5), np.eye(3), np.zeros(3), (64, 64), "ir")
    img = np.random.default_rng(0).random((64, 64)).astype(np.float32)
    depth = np.full((64, 64), 400.0, np.float32)
    r = Realism(skin_scatter_mm=4.0, skin_scatter_fraction=1.0)
    for q in (1.0, 0.25):
        out = subsurface_blur(img, depth, np.zeros((64, 64)), cam, r, foreshortening=np.full((64, 64), q))
        sigma = 4.0 * 300.0 / 400.0 * np.sqrt(q)  # 3 px facing the camera, 1.5 px at cos = 0.25
        expect = ndimage.gaussian_filter(img.astype(np.float64), sigma, mode="constant")
        norm = ndimage.gaussian_filter(np.ones((64, 64)), sigma, mode="constant")  # normalised over the surface
        assert np.abs(out - expect / norm)[8:-8, 8:-8].max() < 2e-3
