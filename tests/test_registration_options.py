"""The options of the registration stage: checked, recorded, listed and settable (``lipcap template``/``register``)."""

from __future__ import annotations

import dataclasses
import json
import shutil

import pytest

from lipcap.cli import main
from registration.options import RegisterOptions, TemplateOptions, WrapOptions


def _walk(obj):
    """Every field of a flat options dataclass as name -> value, tuples as lists (an independent walk)."""
    return {f.name: list(getattr(obj, f.name)) if isinstance(getattr(obj, f.name), tuple) else getattr(obj, f.name)
            for f in dataclasses.fields(obj)}


#: For each options class, values other than the defaults for every field.
CHANGED = {
    TemplateOptions: {"min_markers": 5, "max_lip_gap_mm": 7.5, "merge_mm": 1.0, "contour_spacing_mm": 2.0,
                      "stages": (50.0, 4.0), "method": "arap", "arap_stages": (100.0, 10.0, 3.0, 5.0, 2.0),
                      "facing_cos": 0.3, "contour_weight": 1.0, "fit_scale": True, "neutral_frames": 3, "neutral_match_mm": 0.5, "stereo_gap_mm": 0.5,
                      "approach_mm": 0.0, "faint_markers": False, "lip_slide_radius_mm": 0.0,
                      "lip_slide_gate_mm": 1.0, "lip_slide_smooth": 3.0, "lip_modes": False,
                      "lip_mode_names": ("closure",), "lip_mode_bound": 2.0, "lip_mode_gate_mm": 2.0,
                      "lip_mode_surface_weight": 0.5, "lip_mode_damping": 0.01, "marker_spacing_mm": 3.0,
                      "contour_clearance_mm": 1.0},
    RegisterOptions: {"use_markers": False, "iterations": 4, "gate_px": 6.5, "landmark_weight": 3.0, "rounds": 2,
                      "facing_cos": 0.7, "contour_gate_mm": 1.0, "lift_agree_mm": 3.0, "start": "previous",
                      "stiffness": (10.0, 1.0), "articulate": False, "articulation_bound": 5.0,
                      "articulated_stiffness": (50.0, 5.0), "solver_tolerance": 1e-5,
                      "faint_outline": False, "refine_pose": False, "pose_surface_weight": 3.0,
                      "noise_reference_mm": 0.5},
}


@pytest.mark.parametrize("cls", [TemplateOptions, RegisterOptions])
def test_options_round_trip_through_their_json_record(cls):
    assert set(CHANGED[cls]) == {f.name for f in dataclasses.fields(cls)}  # every field is exercised
    opts = cls(**CHANGED[cls])
    record = json.loads(json.dumps(opts.to_dict()))
    assert cls.from_dict(record) == opts
    assert record == {k: list(v) if isinstance(v, tuple) else v for k, v in CHANGED[cls].items()}
    assert cls.from_dict({}) == cls()


def test_the_former_name_wrap_options_is_the_template_options():
    assert WrapOptions is TemplateOptions


@pytest.mark.parametrize("cls, key, value", [
    (TemplateOptions, "min_markers", 0),
    (TemplateOptions, "min_markers", 2),
    (TemplateOptions, "max_lip_gap_mm", 0.0),
    (TemplateOptions, "method", "icp"),
    (TemplateOptions, "stages", (100.0, 6.0, 10.0)),  # not two numbers per stage
    (TemplateOptions, "arap_stages", (200.0, 50.0, 2.5, 8.0, 3.0)),  # iterations not whole
    (TemplateOptions, "facing_cos", 1.5),
    (TemplateOptions, "lip_mode_gate_mm", 0.0),
    (RegisterOptions, "solver_tolerance", 0.0),
    (RegisterOptions, "solver_tolerance", 0.1),
    (TemplateOptions, "lip_mode_bound", -1.0),
    (RegisterOptions, "iterations", 0),
    (RegisterOptions, "rounds", 0),
    (RegisterOptions, "gate_px", -1.0),
    (RegisterOptions, "contour_gate_mm", 0.0),
    (RegisterOptions, "start", "middle"),
    (RegisterOptions, "use_markers", "yes"),
])
def test_an_out_of_range_option_is_a_value_error_naming_it(cls, key, value):
    with pytest.raises(ValueError, match=rf"^option {key}\b"):
        cls(**{key: value})


def test_the_library_refuses_options_of_another_type():
    from registration.take import register_take
    from registration.wrap import wrap_template

    with pytest.raises(TypeError, match="options must be a RegisterOptions"):
        register_take("no-take", "no-template", options={"rounds": 2})
    with pytest.raises(TypeError, match="options must be a TemplateOptions"):
        wrap_template("no-take", "no-out", frame=0, options=RegisterOptions())


@pytest.mark.parametrize("verb, cls", [("template", TemplateOptions), ("register", RegisterOptions)])
def test_show_options_lists_every_field_with_its_default(verb, cls, capsys):
    with pytest.raises(SystemExit) as e:
        main([verb, "--show-options", "--json"])
    assert e.value.code == 0
    shown = json.loads(capsys.readouterr().out)
    walked = _walk(cls())
    assert [r["name"] for r in shown["fields"]] == list(walked)
    assert {r["name"]: r["default"] for r in shown["fields"]} == walked
    assert all(r["help"] for r in shown["fields"])


def test_show_options_pins_todays_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["template", "--show-options", "--json"])
    assert json.loads(capsys.readouterr().out)["options"]["min_markers"] == 12
    with pytest.raises(SystemExit):
        main(["register", "--show-options", "--json"])
    shown = json.loads(capsys.readouterr().out)["options"]
    assert shown["rounds"] == 3 and shown["contour_gate_mm"] == 1.5


@pytest.mark.parametrize("argv, want", [
    (["template", "T", "-o", "O", "--min-markers", "7"], {"min_markers": 7}),
    (["template", "T", "-o", "O", "--max-lip-gap", "6", "--scale"], {"max_lip_gap_mm": 6.0, "fit_scale": True}),
    (["template", "T", "-o", "O", "--set", "stages=50,4"], {"stages": [50.0, 4.0]}),
    (["template", "T", "-o", "O", "--neutral-frames", "1"], {"neutral_frames": 1}),
    (["register", "T", "--template", "P", "--no-markers"], {"use_markers": False}),
    (["register", "T", "--template", "P", "--set", "gate_px=4", "--set", "start=previous"],
     {"gate_px": 4.0, "start": "previous"}),
])
def test_shorthand_flags_and_set_give_the_options_shown(argv, want, capsys):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--show-options", "--json"])
    assert e.value.code == 0
    shown = json.loads(capsys.readouterr().out)["options"]
    assert {k: shown[k] for k in want} == want


@pytest.mark.parametrize("argv, words", [
    (["template", "T", "-o", "O", "--set", "min_markers=2"], "option min_markers = 2: must be a whole number >= 3"),
    (["template", "T", "-o", "O", "--min-markers", "1"], "option min_markers = 1"),
    (["template", "T", "-o", "O", "--max-lip-gap", "0"], "option max_lip_gap_mm = 0.0"),
    (["template", "T", "-o", "O", "--set", "method=icp"], "option method = 'icp'"),
    (["template", "T", "-o", "O", "--min-markers", "5", "--set", "min_markers=6"], "--set min_markers=... and"),
    (["template", "T", "-o", "O", "--scale", "--set", "fit_scale=false"], "--set fit_scale=... and"),
    (["template", "T", "-o", "O", "--neutral-frames", "0"], "option neutral_frames = 0"),
    (["register", "T", "--template", "P", "--set", "rounds=0"], "option rounds = 0"),
    (["register", "T", "--template", "P", "--set", "wobble=1"], "unknown option wobble"),
    (["register", "T", "--template", "P", "--no-markers", "--set", "use_markers=true"], "--set use_markers=... and"),
])
def test_a_bad_or_doubly_given_option_is_a_one_line_usage_error(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err


@pytest.fixture(scope="module")
def registered(tmp_path_factory):
    """A small rendered take (320 x 256, three frames), reconstructed with SGBM and registered cheaply."""
    from sample_rigs.template import template_from_truth

    root = tmp_path_factory.mktemp("regopts")
    take = root / "take"
    assert main(["rig", "render", "--seconds", "0.05", "--width", "320", "--height", "256", "--seed", "7",
                 "--jobs", "1", "--out", str(take)]) == 0
    shutil.copy2(take / "truth" / "rig.yaml", take / "rig.yaml")
    assert main(["reconstruct", str(take), "--jobs", "1", "--method", "sgbm"]) == 0
    tpl = template_from_truth(take, root / "template")
    cheap = ["--set", "iterations=2", "--set", "rounds=1"]
    assert main(["register", str(take), "--template", str(tpl), "--jobs", "1", "--json", *cheap]) == 0
    return {"take": take, "template": tpl}


def test_set_is_recorded_in_the_sequence_and_the_frame_keys_and_redoes_the_frames(registered, capsys):
    take, tpl = registered["take"], registered["template"]
    capsys.readouterr()
    argv = ["register", str(take), "--template", str(tpl), "--jobs", "1", "--json", "--set", "iterations=2"]
    assert main([*argv, "--set", "rounds=1"]) == 0  # the same options: every frame reused
    assert json.loads(capsys.readouterr().out)["reused"] == 3
    assert main([*argv, "--set", "rounds=2"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["redone"] == {"settings": 3} and s["reused"] == 0
    want = RegisterOptions(iterations=2, rounds=2)
    meta = json.loads((take / "registered" / "meta.json").read_text())
    assert RegisterOptions.from_dict(meta["options"]) == want
    for f in range(3):
        rec = json.loads((take / "registered.work" / f"{f:06d}.json").read_text())
        assert rec["key"]["settings"] == want.to_dict()
