"""Stage options (lipcap.options) and the capture stage's (capture.options): checked, printed, recorded, settable."""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from capture.options import DisparityOptions, FuseOptions, MatchOptions, ReconstructOptions, SgbmOptions
from capture.pfm import read_pfm
from capture.reconstruct import match_pair, pair_setup, read_image, reconstruct_take
from lipcap.cli import main
from lipcap.errors import UsageError
from lipcap.options import Options, add_options, option, options_from_args
from lipcap.rigfile import read_rig
from fuzzing import examples
from scenes import make_take


@dataclasses.dataclass(frozen=True)
class _Inner(Options):
    depth: int = option(2, "an int with a range", min=1, max=5)


@dataclasses.dataclass(frozen=True)
class _Every(Options):
    """One option of every kind the command line parses."""

    count: int = option(3, "an int", min=0)
    scale: float = option(1.5, "a float", min=0.0, min_open=True)
    flag: bool = option(True, "a bool")
    mode: str = option("a", "a choice", choices=("a", "b"))
    limit: float | None = option(None, "an optional float", max=10.0)
    size: tuple[float, float, float] = option((1.0, 2.0, 3.0), "a tuple", min=0.0)
    inner: _Inner = option(_Inner, "a sub-step")


def _leaf_names(cls, prefix=""):
    """Every option's dotted name, walked from the dataclass fields (independent of lipcap.options)."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out += _leaf_names(hints[f.name], f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out


def _args(cls, argv):
    p = argparse.ArgumentParser()
    p.add_argument("--json", action="store_true")
    add_options(p, cls)
    return p.parse_args(argv)


# -- the generic machinery ------------------------------------------------------------------------
def test_to_dict_from_dict_round_trip_through_json_keeps_every_option():
    o = ReconstructOptions(method="sgbm", grazing_limit_deg=None, volume_mm=(100.0, 120.0, 90.0),
                           match=MatchOptions(grow=0, lr_band=None, refine=False, p1=0.2, p2=0.9),
                           sgbm=SgbmOptions(block_size=7), fuse=FuseOptions(stride=3, min_component_pixels=50))
    back = ReconstructOptions.from_dict(json.loads(json.dumps(o.to_dict())))
    assert back == o and back != ReconstructOptions()
    assert back.volume_mm == (100.0, 120.0, 90.0) and back.match.lr_band is None
    # and a dict of only some keys takes the defaults for the others
    assert ReconstructOptions.from_dict({"fuse": {"stride": 3}}) == ReconstructOptions(fuse=FuseOptions(stride=3))


def test_options_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        MatchOptions().grow = 3


@pytest.mark.parametrize("data, name", [
    ({"match": {"grow": -1}}, "match.grow"),
    ({"match": {"grow": 1.5}}, "match.grow"),
    ({"match": {"refine": 1}}, "match.refine"),
    ({"fuse": {"stride": True}}, "fuse.stride"),
    ({"method": "ours"}, "method"),
    ({"volume_mm": [1.0, 2.0]}, "volume_mm"),
    ({"match": {"p1": 0.5, "p2": 0.2}}, "match.p2"),
])
def test_a_bad_value_is_refused_naming_the_option(data, name):
    with pytest.raises(ValueError, match=rf"option {name}\b"):
        ReconstructOptions.from_dict(data)


def test_an_unknown_key_is_refused_naming_it():
    with pytest.raises(ValueError, match=r"unknown option match\.gorw"):
        ReconstructOptions.from_dict({"match": {"gorw": 3}})
    with pytest.raises(ValueError, match=r"unknown option stride \(did you mean fuse\.stride\?\)"):
        ReconstructOptions().with_values({"stride": 3})


def test_show_options_lists_every_field_with_value_type_and_help(capsys):
    with pytest.raises(SystemExit) as ex:
        options_from_args(_args(_Every, ["--set", "inner.depth=4", "--show-options"]), _Every)
    assert ex.value.code == 0
    text = capsys.readouterr().out
    for name in _leaf_names(_Every):
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(name + " "))
        f = {"inner.depth": dataclasses.fields(_Inner)[0]}.get(name) or \
            next(f for f in dataclasses.fields(_Every) if f.name == name)
        assert f.metadata["help"] in line
    assert "inner.depth = 4 (default 2)" in " ".join(text.split())
    assert "[tuple of 3 float:" in text and "[float or none:" in text


@pytest.mark.parametrize("verb, cls", [("reconstruct", ReconstructOptions), ("disparity", DisparityOptions),
                                       ("bench reconstruct", ReconstructOptions)])
def test_each_verbs_show_options_json_lists_every_option_and_exits_0(verb, cls, capsys):
    with pytest.raises(SystemExit) as ex:
        main([*verb.split(), "--show-options", "--json", "--set", "fuse.stride=3" if cls is ReconstructOptions
              else "match.grow=4"])
    assert ex.value.code == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in out["fields"]] == _leaf_names(cls)
    assert all(r["help"] and r["type"] for r in out["fields"])
    expect = cls().with_values({"fuse.stride": 3} if cls is ReconstructOptions else {"match.grow": 4})
    assert cls.from_dict(out["options"]) == expect


@pytest.mark.parametrize("argv, method", [(["--method", "sgbm"], "sgbm"), (["--matcher", "ours"], "zncc-sgm"),
                                          ([], "zncc-sgm")])
def test_method_flag_and_its_old_names_set_the_method_option(argv, method, capsys):
    with pytest.raises(SystemExit):
        main(["disparity", *argv, "--show-options", "--json"])
    assert json.loads(capsys.readouterr().out)["options"]["method"] == method


def test_set_parses_every_type():
    o = options_from_args(_args(_Every, ["--set", "count=7", "--set", "scale=2.5", "--set", "flag=no",
                                         "--set", "mode=b", "--set", "limit=4", "--set", "size=4,5,6.5",
                                         "--set", "inner.depth=5"]), _Every)
    assert o == _Every(count=7, scale=2.5, flag=False, mode="b", limit=4.0, size=(4.0, 5.0, 6.5), inner=_Inner(5))
    assert options_from_args(_args(_Every, ["--set", "limit=none", "--set", "flag=true"]), _Every).limit is None
    assert options_from_args(_args(_Every, []), _Every) == _Every()


@pytest.mark.parametrize("item, words", [
    ("count=x", ["count", "whole number"]),
    ("count=-1", ["count", ">= 0"]),
    ("scale=0", ["scale", "> 0.0"]),
    ("flag=maybe", ["flag", "true or false"]),
    ("mode=c", ["mode", "one of a, b"]),
    ("limit=11", ["limit", "<= 10.0", "or none"]),
    ("size=1,2", ["size", "3 comma-separated"]),
    ("inner.depth=9", ["inner.depth", "<= 5"]),
    ("inner=3", ["inner", "inner.depth"]),
    ("nope=1", ["unknown option nope"]),
    ("count", ["KEY=VALUE"]),
])
def test_a_bad_set_is_a_one_line_usage_error_naming_the_key_and_what_it_allows(item, words):
    with pytest.raises(UsageError) as ex:
        options_from_args(_args(_Every, ["--set", item]), _Every)
    msg = str(ex.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_a_bad_set_on_the_command_line_exits_2_with_one_line(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path), "--set", "match.grow=many"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "match.grow" in err and "whole number" in err
    assert main(["reconstruct", str(tmp_path), "--method", "sgbm", "--set", "method=zncc-sgm"]) == 2
    assert "method" in capsys.readouterr().err


_PATHS = _leaf_names(ReconstructOptions)
_TEXT = st.one_of(st.text(max_size=12), st.sampled_from(["none", "1", "-1", "0.5", "1e9", "nan", "inf", "true",
                                                         "1,2,3", "zncc-sgm", "3,", ""]))


@settings(max_examples=examples(100), deadline=None)
@given(key=st.one_of(st.sampled_from(_PATHS), st.text(max_size=10)), text=_TEXT)
def test_any_set_gives_options_or_a_one_line_usage_error(key, text):
    try:
        o = options_from_args(_args(ReconstructOptions, [f"--set={key}={text}"]), ReconstructOptions)
    except UsageError as e:
        assert "\n" not in str(e)
    else:
        assert ReconstructOptions.from_dict(o.to_dict()) == o


_JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-5, 200), st.floats(allow_nan=True),
                               st.text(max_size=8)),
                     lambda inner: st.one_of(st.lists(inner, max_size=4),
                                             st.dictionaries(st.sampled_from(["match", "grow", "fuse", "stride",
                                                                              "method", "volume_mm", "x"]),
                                                             inner, max_size=4)), max_leaves=12)


@settings(max_examples=examples(100), deadline=None)
@given(data=st.dictionaries(st.sampled_from(["match", "fuse", "sgbm", "method", "volume_mm", "grazing_limit_deg",
                                             "nope"]), _JSON, max_size=4))
def test_any_recorded_dict_gives_options_or_a_value_or_type_error(data):
    try:
        o = ReconstructOptions.from_dict(data)
    except (ValueError, TypeError) as e:
        assert "option" in str(e) or "from_dict" in str(e)
    else:
        assert ReconstructOptions.from_dict(o.to_dict()) == o


# -- each capture option's range -------------------------------------------------------------------
#: option -> (values allowed at the edges, values refused just beyond them)
RANGES = {
    "method": (["zncc-sgm", "sgbm"], ["ours", "SGBM", 1, "census-sgm"]),  # census-sgm: lipcap disparity only
    "grazing_limit_deg": ([90.0, 0.5, None], [0.0, 90.5, -10.0]),
    "half_window_zncc": ([-1.0, 1.0, None], [-1.01, 1.01]),
    "opening_depth_mm": ([0.01, 50.0, None], [0.0, -1.0]),
    "opening_lip_hue": ([0.0, 1.0, None], [-0.01, 1.01]),
    "volume_mm": ([(1.0, 1.0, 1.0)], [(0.0, 1.0, 1.0), (1.0, 1.0), (1.0, -2.0, 1.0)]),
    "match.levels": ([0, 8, None], [-1, 9, 1.0]),
    "match.max_coarse_disparities": ([1], [0]),
    "match.coarse_radius": ([1, 15], [0, 16]),
    "match.band": ([1, 16], [0, 17]),
    "match.band_radius": ([1, 15], [0, 16]),
    "match.p1": ([0.0, 0.6], [-0.1]),
    "match.p2": ([0.1, 5.0], [0.05, -1.0]),
    "match.refine": ([True, False], [0, "yes"]),
    "match.refine_sigma": ([0.1, 20.0], [0.0, 20.5]),
    "match.refine_iterations": ([1, 100], [0, 101]),
    "match.lr_check": ([True, False], [None]),
    "match.lr_tolerance": ([0.1], [0.0]),
    "match.lr_band": ([1, 16, None], [0, 17]),
    "match.min_zncc": ([-1.0, 1.0], [-1.5, 1.5]),
    "match.min_texture": ([0.0], [-0.1]),
    "match.median_tolerance": ([0.1, None], [0.0]),
    "match.speckle_size": ([0, None], [-1]),
    "match.crop_to_matches": ([True, False], [None]),
    "match.grow": ([0, 100], [-1, 101]),
    "match.grow_sigma": ([0.5, 20.0], [0.0, 21.0]),
    "match.grow_tolerance": ([0.1], [0.0]),
    "match.grow_max_residual": ([0.1], [0.0]),
    "match.grow_side_zncc": ([-1.0, 1.0], [-1.1, 1.1]),
    "match.grow_iterations": ([1, 100], [0, 101]),
    "match.grow_max_step": ([0.01, None], [0.0, -0.1]),
    "match.grow_tries": ([1, 100, None], [0, 101]),
    "match.grow_support": ([0.0, 1.0, None], [-0.1, 1.1]),
    "match.grow_support_window": ([3, 51], [1, 4, 53]),
    "match.row_zncc": ([-1.0, 1.0, None], [-1.1, 1.1]),
    "match.row_length": ([3, 31], [1, 4, 33]),
    "match.row_window_zncc": ([-1.0, 1.0], [1.1]),
    "match.temporal_band": ([1, 16, None], [0, 17]),
    "match.temporal_min_zncc": ([-1.0, 1.0], [-1.1, 1.1]),
    "match.temporal_tile": ([8, 512], [7, 513]),
    "match.temporal_tile_fraction": ([0.0, 1.0], [-0.1, 1.1]),
    "match.temporal_margin": ([0, 256], [-1, 257]),
    "temporal_segment": ([1, 10000], [0]),
    "sgbm.block_size": ([1, 11], [0, 4, 13]),
    "fuse.stride": ([1, 64], [0, 65]),
    "fuse.cut_factor": ([0.1], [0.0]),
    "fuse.min_component_pixels": ([1, None], [0]),
    "fuse.same_surface_mm": ([0.1], [0.0]),
    "fuse.outlier_neighbours": ([1, 1000], [0, 1001]),
    "fuse.outlier_std": ([0.1], [0.0]),
    # lipcap disparity's census-sgm (DisparityOptions only); the census window has at most 64 neighbours
    "photo.census_radius_y": ([0, 3], [-1, 4, 33, 1.0]),
    "photo.census_radius_x": ([0, 4], [-1, 5, 33]),
    "photo.lambda_census": ([0.1], [0.0, -1.0]),
    "photo.lambda_ad": ([0.1], [0.0, -1.0]),
    "photo.p1": ([0.0, 3.0], [-0.1]),
    "photo.p2": ([0.5, 100.0], [0.4, -1.0]),
    "photo.p2_tau": ([0.1], [0.0]),
    "photo.lr_tolerance": ([0, 5], [-1, 0.5]),
    "photo.lr_noisy_sigma": ([0.0], [-0.1]),
    "photo.noise_scaled": ([True, False], [0, "yes"]),
    "photo.zncc_radius": ([1], [0]),
    "photo.min_zncc": ([0.0, 1.0], [-0.1, 1.1]),
    "photo.texture_snr": ([0.0], [-0.1]),
    "photo.fixed_min_texture": ([0.0], [-0.1]),
    "photo.segment_sigma": ([0.0], [-0.1]),
    "photo.segment_k": ([0.1], [0.0]),
    "photo.segment_min_size": ([1], [0]),
    "photo.plane_min_support": ([0.0, 1.0], [-0.1, 1.1]),
    "photo.plane_min_pixels": ([3], [2]),
    "photo.plane_max_rms": ([0.0], [-0.1]),
    "photo.median_radius": ([0, 5], [-1, 2.5]),
    "photo.median_sigma": ([0.1], [0.0]),
    "photo.confidence_plane": ([0.0, 1.0], [-0.1, 1.1]),
    "photo.confidence_background": ([0.0, 1.0], [-0.1, 1.1]),
    "photo.min_confidence": ([0.0, 1.0], [-0.1, 1.1]),
}


def _owner(name):
    """The options class an entry of RANGES is checked on: census-sgm's are lipcap disparity's alone."""
    return DisparityOptions if name.startswith("photo.") else ReconstructOptions


def test_every_capture_option_has_its_range_checked_here():
    assert sorted(RANGES) == sorted(set(_leaf_names(ReconstructOptions)) | set(_leaf_names(DisparityOptions)))


@pytest.mark.parametrize("name", sorted(RANGES))
def test_each_capture_option_accepts_its_range_and_refuses_beyond_it(name):
    good, bad = RANGES[name]
    cls = _owner(name)
    for v in good:
        o = cls().with_values({name: v})
        got = o
        for part in name.split("."):
            got = getattr(got, part)
        assert got == (tuple(v) if isinstance(v, list) else v)
    for v in bad:
        with pytest.raises(ValueError, match=rf"option {name}\b"):
            cls().with_values({name: v})


def test_match_options_check_at_construction_and_match_stereo_refuses_another_type():
    from capture.match import match_stereo

    with pytest.raises(ValueError, match="option grow"):
        MatchOptions(grow=-1)
    with pytest.raises(TypeError, match="options"):
        match_stereo(np.zeros((8, 8)), np.zeros((8, 8)), min_disparity=0, num_disparities=4, options={"grow": 1})


# -- recorded in the artefacts, keyed for resume, shared by both verbs ------------------------------
@pytest.fixture(scope="module")
def take(tmp_path_factory):
    root = tmp_path_factory.mktemp("options_take")
    make_take(root, frames=1, width=320, height=256, noise=1.5, seed=4)
    return root


def _copy(take, dst):
    import shutil

    shutil.copytree(take / "images", dst / "images")
    shutil.copy(take / "rig.yaml", dst / "rig.yaml")
    return dst


SGBM = ReconstructOptions(method="sgbm")


def test_options_recorded_in_quality_json_and_each_frame_json_equal_the_options_given(take, tmp_path):
    root = _copy(take, tmp_path)
    given = SGBM.with_values({"fuse.stride": 3, "sgbm.block_size": 7, "match.grow": 2, "grazing_limit_deg": 70.0})
    reconstruct_take(root, options=given, jobs=1, progress=False)
    q = json.loads((root / "surfaces" / "quality.json").read_text())
    assert q["options"] == given.to_dict()
    assert ReconstructOptions.from_dict(q["options"]) == given
    frame = json.loads((root / "surfaces" / "000000.json").read_text())
    assert ReconstructOptions.from_dict(frame["options"]) == given
    assert frame["key"]["settings"] == given.to_dict() and frame["method"] == "sgbm"


def test_changing_any_one_option_redoes_the_frame_and_the_same_options_reuse_it(take, tmp_path):
    root = _copy(take, tmp_path)
    js = root / "surfaces" / "000000.json"
    reconstruct_take(root, options=SGBM, jobs=1, progress=False)
    t0 = js.stat().st_mtime_ns
    assert reconstruct_take(root, options=SGBM, jobs=1, progress=False)["reused"] == 1
    assert js.stat().st_mtime_ns == t0
    last = SGBM
    # fusion settings (not keyed before the options object) and a setting of the other method too
    for change in ({"fuse.outlier_std": 2.5}, {"sgbm.block_size": 3}, {"match.min_zncc": 0.5}):
        opts = last.with_values(change)
        s = reconstruct_take(root, options=opts, jobs=1, progress=False)
        assert s["redone"] == {"settings": 1} and s["reused"] == 0, change
        assert js.stat().st_mtime_ns != t0
        t0 = js.stat().st_mtime_ns
        assert json.loads(js.read_text())["key"]["settings"] == opts.to_dict()
        last = opts


def test_reconstruct_on_the_command_line_records_set_values(take, tmp_path):
    root = _copy(take, tmp_path)
    assert main(["reconstruct", str(root), "--jobs", "1", "--method", "sgbm", "--stride", "3",
                 "--set", "fuse.outlier_neighbours=12", "-q"]) == 0
    q = json.loads((root / "surfaces" / "quality.json").read_text())
    assert ReconstructOptions.from_dict(q["options"]) == SGBM.with_values({"fuse.stride": 3,
                                                                           "fuse.outlier_neighbours": 12})


def _rectified_pair(take, tmp_path):
    rig = read_rig(take / "rig.yaml")
    pair = rig.pairs[0]
    rect, d0, n = pair_setup(take / "rig.yaml", pair)
    a = read_image(take / "images" / rect.left.name / "000000.png")
    b = read_image(take / "images" / rect.right.name / "000000.png")
    L, R = rect.rectify(a, b)
    # float TIFFs hold exactly the rectified images match_pair matches
    for name, img in (("l.tif", L), ("r.tif", R), ("m.png", rect.valid_left.astype(np.uint8) * 255)):
        assert cv2.imwrite(str(tmp_path / name), img)
    assert np.array_equal(cv2.imread(str(tmp_path / "l.tif"), cv2.IMREAD_UNCHANGED), L)
    return a, b, rect, d0, n


def test_disparity_command_gives_reconstructs_matching_step_and_a_set_value_changes_both(take, tmp_path):
    a, b, rect, d0, n = _rectified_pair(take, tmp_path)
    # match_pair without its two filters after the matching step is that step alone
    step = ReconstructOptions(grazing_limit_deg=None, half_window_zncc=None)

    def cli(*extra):
        out = tmp_path / "d.pfm"
        assert main(["disparity", str(tmp_path / "l.tif"), str(tmp_path / "r.tif"), "-o", str(out), "--overwrite",
                     "--mask", str(tmp_path / "m.png"), "--min-disparity", str(d0), "--num-disparities", str(n),
                     "-q", *extra]) == 0
        return read_pfm(out, nan_for_inf=True, channels=1)

    ours = match_pair(a, b, rect, d0, n, options=step)[0]
    d = cli()
    assert np.isfinite(ours).mean() > 0.1
    np.testing.assert_array_equal(d, ours)
    fewer = match_pair(a, b, rect, d0, n, options=step.with_values({"match.grow": 0}))[0]
    d_fewer = cli("--set", "match.grow=0")
    np.testing.assert_array_equal(d_fewer, fewer)
    assert np.isfinite(fewer).sum() < np.isfinite(ours).sum()  # the growth passes add matches
