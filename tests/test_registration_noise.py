"""The registration's stiffness scaled by each frame's surface noise: the record's reader and the rule."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from registration.take import stiffness_scale, surface_noise


def _record(tmp_path, payload, name="000003.json"):
    p = tmp_path / name
    p.write_text(payload if isinstance(payload, str) else json.dumps(payload))
    return p


def test_the_noise_is_the_records_overlap_separation(tmp_path):
    p = _record(tmp_path, {"frame": 3, "fusion": {"overlap_rms_separation_mm": 0.4748, "vertices": 25263}})
    assert surface_noise(p) == pytest.approx(0.4748, rel=1e-12)


def test_an_offset_between_the_pods_is_not_counted_as_noise(tmp_path):
    # separations with a spread of 0.3 mm about an offset of 0.4 mm (a calibration error): RMS 0.5 mm
    p = _record(tmp_path, {"fusion": {"overlap_rms_separation_mm": 0.5, "overlap_median_separation_mm": -0.4}})
    assert surface_noise(p) == pytest.approx(0.3, rel=1e-9)


@pytest.mark.parametrize("payload", [
    "", "{", "[]", "null", json.dumps({"fusion": {}}), json.dumps({"fusion": None}),
    json.dumps({"fusion": {"overlap_rms_separation_mm": "0.3"}}),
    json.dumps({"fusion": {"overlap_rms_separation_mm": True}}),
    json.dumps({"fusion": {"overlap_rms_separation_mm": -0.2}}),
    json.dumps({"fusion": {"overlap_rms_separation_mm": 0}}),
    json.dumps({"fusion": {"overlap_rms_separation_mm": None}}),  # lipcap's own record where the pods did not overlap
    json.dumps({"fusion": {"overlap_rms_separation_mm": 0.3, "overlap_median_separation_mm": "x"}}),
    json.dumps({"fusion": {"overlap_rms_separation_mm": 0.3, "overlap_median_separation_mm": 0.3}}),
    json.dumps({"fusion": [0.3]}),
    '{"fusion": {"overlap_rms_separation_mm": 1e999}}',
    "[" * 5000 + "]" * 5000,  # nested beyond the parser's recursion limit
    '{"fusion": {"overlap_rms_separation_mm": NaN}}',
    '{"fusion": {"overlap_rms_separation_mm": Infinity}}',
])
def test_a_record_without_a_usable_figure_gives_none(tmp_path, payload):
    assert surface_noise(_record(tmp_path, payload)) is None


def test_an_absurd_figure_is_read_and_its_scale_clamped(tmp_path):
    p = _record(tmp_path, '{"fusion": {"overlap_rms_separation_mm": 100000000000000000000000000}}')  # beyond 64 bits
    assert surface_noise(p) == 1e26 and stiffness_scale(surface_noise(p), 0.25) == 16.0


def test_a_missing_record_gives_none(tmp_path):
    assert surface_noise(tmp_path / "000000.json") is None
    assert surface_noise(tmp_path) is None  # a folder where the record should be


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_give_none_or_a_positive_figure(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("noise") / "000000.json"
    p.write_bytes(data)
    v = surface_noise(p)
    assert v is None or (isinstance(v, float) and math.isfinite(v) and v > 0)


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.integers(), st.floats(), st.booleans(), st.none(), st.text(max_size=4)),
       st.one_of(st.integers(), st.floats(), st.none(), st.just("absent")))
def test_any_figures_give_none_or_a_positive_noise_and_a_bounded_scale(tmp_path_factory, rms, median):
    fusion = {"overlap_rms_separation_mm": rms}
    if median != "absent":
        fusion["overlap_median_separation_mm"] = median
    p = tmp_path_factory.mktemp("noise") / "000000.json"
    p.write_text(json.dumps({"fusion": fusion}))
    v = surface_noise(p)
    assert v is None or (isinstance(v, float) and math.isfinite(v) and v > 0)
    for ref in (0.25, 1e-200, 1e200):
        s = stiffness_scale(v, ref)
        assert 0.25 <= s <= 16.0


@settings(max_examples=200, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=5),
                    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.sampled_from(
                        ["fusion", "overlap_rms_separation_mm", "x"]), kids, max_size=3), max_leaves=8))
def test_any_json_gives_none_or_a_positive_figure(tmp_path_factory, obj):
    p = tmp_path_factory.mktemp("noise") / "000000.json"
    p.write_text(json.dumps(obj))
    v = surface_noise(p)
    assert v is None or (isinstance(v, float) and math.isfinite(v) and v > 0)


@pytest.mark.parametrize("noise, reference, expected", [
    (0.25, 0.25, 1.0),
    (0.5, 0.25, 4.0),            # twice the noise: four times the variance
    (0.4748, 0.25, 3.61),        # the bench chain's 640 x 512 take
    (1e300, 1e-200, 16.0),       # far beyond the bounds: clamped, no overflow
    (float("nan"), 0.25, 1.0),
    (0.2580, 0.25, 1.07),        # its full-size take
    (0.05, 0.25, 0.25),          # clamped below
    (2.0, 0.25, 16.0),           # clamped above
    (None, 0.25, 1.0),           # no record: unscaled
    (0.5, None, 1.0),            # scaling off
])
def test_the_scale_is_the_variance_ratio_within_its_bounds(noise, reference, expected):
    got = stiffness_scale(noise, reference)
    assert got == pytest.approx(expected, rel=5e-3)
    if noise is not None and reference is not None and math.isfinite(noise) and noise < 1e100:
        assert got == pytest.approx(min(max((noise / reference) ** 2, 0.25), 16.0), rel=5e-3)
