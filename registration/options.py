"""The options of the registration stage: ``lipcap template`` and ``lipcap register``.

Two frozen :class:`lipcap.options.Options` dataclasses, their defaults the
production settings: :class:`TemplateOptions` for the wrap of the base mesh
(:func:`registration.wrap.wrap_template`, recorded in ``TEMPLATE/template.json``)
and :class:`RegisterOptions` for the per-frame registration
(:func:`registration.take.register_take`, recorded in ``registered/meta.json``
and, as the settings of each frame's key, in ``registered.work/``). Both
verbs take ``--set KEY=VALUE`` and ``--show-options``.
"""

from __future__ import annotations

import dataclasses

from lipcap.options import Options, option

__all__ = ["FACING_COS", "LIP_MODE_NAMES", "CONTOUR_GATE_MM", "LIFT_AGREE_MM", "START", "TemplateOptions", "RegisterOptions",
           "WrapOptions"]

#: A vertex gets a closest-point term when it faces an IR camera within 60 degrees
#: (cosine 0.5): beyond that the speckle surface is sparse and what lies nearest is
#: often other skin (a full-size take, 6 frames: skin RMS 0.50 mm at 60 degrees, 1.44 mm
#: at 72, 0.52 mm at 49).
FACING_COS = 0.5

#: A contour marker is pulled to the nearest lifted contour point within this distance.
#: Near the mouth corners the upper and lower painted lines run closer than 3 mm, and a
#: wider gate pulls one lip onto the other's line (full-size take, 6 frames: lip RMS
#: 0.45 mm at 1-2 mm, 0.75 mm at 3 mm, 0.55 mm without the contour lines).
CONTOUR_GATE_MM = 1.5

#: A marker lifted by two colour cameras to points farther apart than this is not used
#: in that frame (one of its two tracks holds another marker's dot).
LIFT_AGREE_MM = 2.0

#: Where each frame's fit starts: ``"template"``, the template posed rigidly by the
#: frame's markers (every frame on its own, so no error carries from frame to frame),
#: or ``"previous"``, the previous frame's result.
START = "template"

#: The lip modes the wrap fits by default. A neutral frame's lips differ from the base's
#: mostly by their closure (and a little protrusion); the frame's surface and the painted
#: upper outline (the lower one is too faint to be seen as a line at 640x512) do not tell
#: spread, raise and tuck apart from the subject's other shape (clean 640x512 take, subject
#: 1, frame 0: template lip RMS 0.56 mm with no modes, 0.43 with closure, 0.32 with closure
#: and protrusion, 0.57 with all five; the true coefficients give 0.29).
LIP_MODE_NAMES = ("closure", "protrusion")

#: values per stage of ``TemplateOptions.stages`` and ``arap_stages``
_NORMAL_STAGE, _ARAP_STAGE = 2, 5


@dataclasses.dataclass(frozen=True)
class TemplateOptions(Options):
    """Every option of the wrap (``lipcap template``); recorded in the template's ``template.json``.

    ``stages`` and ``arap_stages`` are flat tuples, stage after stage (2 and
    5 numbers per stage), so that ``--set stages=100,6,10,3`` sets them.
    """

    min_markers: int = option(12, "fewest point markers frame N must show (colour cameras merged); fewer is an "
                                  "error suggesting another frame", min=3)
    max_lip_gap_mm: float = option(5.0, "largest opening of the lips at the midline; above it the frame is not "
                                        "neutral", min=0.0, min_open=True)
    merge_mm: float = option(2.0, "dots lifted by two colour cameras within this distance are one marker",
                             min=0.0, min_open=True)
    marker_spacing_mm: float = option(4.0, "dots placed closer than this are one marker, lifted twice (0: off)",
                                      min=0.0)
    contour_clearance_mm: float = option(2.0, "a dot within this distance of the lifted lip outline is a piece of the "
                                              "outline, not a point marker (0: off)", min=0.0)
    faint_markers: bool = option(True, "detect the markers with two thresholds (registration.markers."
                                       "detect_faint_markers): grazing dots and the faint lower lip outline")
    stereo_gap_mm: float = option(1.0, "a dot both colour cameras see, their rays passing within this distance, is "
                                       "triangulated from the two views (0: every dot lifted onto the surface)",
                                  min=0.0)
    approach_mm: float = option(1.0, "a dot seen by one colour camera whose ray misses the surface (its edge) is placed "
                                     "where the ray passes nearest it, if within this distance (0: dropped)", min=0.0)
    contour_spacing_mm: float = option(3.0, "spacing of the contour samples along the lifted lip outline",
                                       min=0.0, min_open=True)
    stages: tuple[float, ...] = option((100.0, 6.0, 10.0, 3.0, 2.0, 1.5),
                                       "method normal, stiff to soft: per stage its weight of the offsets' "
                                       "Laplacian and its largest offset change (mm)", min=0.0)
    method: str = option("normal", "normal: offsets along the aligned base's normals; arap: "
                                   "registration.dense.register_to_surface through arap_stages",
                         choices=("normal", "arap"))
    arap_stages: tuple[float, ...] = option((200.0, 50.0, 6.0, 8.0, 3.0, 50.0, 20.0, 6.0, 4.0, 2.0),
                                            "method arap, per stage: stiffness start, end, iterations, max "
                                            "distance (mm), contour gate (mm)", min=0.0)
    facing_cos: float = option(FACING_COS, "a vertex gets a closest-point term when it faces an IR camera within "
                                           "arccos(facing_cos) and no surface hides it", min=0.0, max=1.0)
    contour_weight: float = option(2.0, "weight of the lip-outline landmarks against the data term", min=0.0)
    lip_slide_radius_mm: float = option(8.0, "method normal: after the fit, the skin within this distance of the base's "
                                             "lip outline slides along itself to put the outline on the painted "
                                             "contour (0: off)", min=0.0)
    lip_slide_gate_mm: float = option(2.0, "an outline point of the base takes the nearest lifted contour point within "
                                           "this distance", min=0.0, min_open=True)
    lip_slide_smooth: float = option(10.0, "weight of the slide's Laplacian against the outline's residuals",
                                     min=0.0, min_open=True)
    lip_modes: bool = option(True, "fit the base's lip articulation modes (its sidecar's 'modes': closure, "
                                   "protrusion, ...) to the surface and the lip contour with the jaw; a base without "
                                   "modes keeps its own lip posture")
    lip_mode_names: tuple[str, ...] = option(LIP_MODE_NAMES, "which of the base's lip modes to fit (none named: all "
                                                             "of them)")
    lip_mode_bound: float = option(3.0, "largest magnitude of each lip mode's coefficient (the mode's unit: mm of "
                                        "closure, protrusion, ...)", min=0.0, min_open=True)
    lip_mode_gate_mm: float = option(3.0, "a vertex (an outline point) the lip modes move takes the nearest surface "
                                          "(contour) point within this distance", min=0.0, min_open=True)
    lip_mode_surface_weight: float = option(1.0, "weight of the surface's point-to-plane residuals in the lip-mode fit "
                                                 "against the lip outline's (along the skin)", min=0.0)
    lip_mode_damping: float = option(1e-3, "weight pulling each lip mode's coefficient towards the base's own posture "
                                           "(0), against the mean squared residuals", min=0.0)
    fit_scale: bool = option(False, "also fit the base's scale in the similarity alignment (a base of another "
                                    "size than the subject)")
    neutral_frames: int = option(6, "frames from N on that are wrapped each and averaged (rigidly aligned on the "
                                    "upper face): the sensor noise of one frame's surface averages out; a frame that "
                                    "is not neutral is left out (1: frame N alone)", min=1, max=60)
    neutral_match_mm: float = option(1.0, "a further frame joins the average when its wrapped lips lie within this "
                                          "RMS distance of frame N's (the lips have not moved)", min=0.0, min_open=True)

    def check(self) -> None:
        for name, per in (("stages", _NORMAL_STAGE), ("arap_stages", _ARAP_STAGE)):
            v = getattr(self, name)
            if not v or len(v) % per:
                raise ValueError(f"option {name} = {list(v)}: must be {per} numbers per stage, at least one stage")
        if any(it != int(it) or it < 1 for it in self.arap_stages[2::_ARAP_STAGE]):
            raise ValueError(f"option arap_stages = {list(self.arap_stages)}: each stage's iterations (its third "
                             "number) must be a whole number >= 1")

    def normal_stages(self) -> list[tuple[float, float]]:
        """``stages`` as (smoothness, gate mm) pairs."""
        s = self.stages
        return [tuple(s[i:i + _NORMAL_STAGE]) for i in range(0, len(s), _NORMAL_STAGE)]

    def arap_stage_list(self) -> list[tuple]:
        """``arap_stages`` as (stiffness start, end, iterations (int), max distance mm, contour gate mm)."""
        s = self.arap_stages
        return [(a, b, int(it), d, g) for a, b, it, d, g in (s[i:i + _ARAP_STAGE] for i in range(0, len(s), _ARAP_STAGE))]


#: the former name of :class:`TemplateOptions`
WrapOptions = TemplateOptions


@dataclasses.dataclass(frozen=True)
class RegisterOptions(Options):
    """Every option of ``lipcap register``; recorded in ``registered/meta.json`` and each frame's key."""

    use_markers: bool = option(True, "track the markers and use them as landmarks; off: geometry alone (a baseline: "
                                     "surfaces do not pin tangential sliding)")
    iterations: int = option(10, "ARAP iterations per frame, shared among the rounds (at least 2 a round)", min=1)
    faint_outline: bool = option(True, "the lip outline carried on where only the faint-marker threshold finds "
                                       "it, round the mouth corners (registration.markers.detect_take_markers); "
                                       "the dots the strict threshold's")
    gate_px: float | None = option(None, "largest jump of a tracked marker between frames in pixels (none: 1.2% of "
                                         "the focal length, at least 3 px)", min=0.0, min_open=True)
    landmark_weight: float = option(1.0, "weight of the marker and contour landmarks against the data term",
                                    min=0.0)
    rounds: int = option(3, "fit rounds per frame; after each, markers the fit could not follow are dropped",
                         min=1)
    facing_cos: float = option(FACING_COS, "a vertex gets a closest-point term when it faces an IR camera within "
                                           "arccos(facing_cos)", min=0.0, max=1.0)
    contour_gate_mm: float = option(CONTOUR_GATE_MM, "a contour sample is pulled to the nearest lifted contour "
                                                     "point within this distance", min=0.0, min_open=True)
    lift_agree_mm: float = option(LIFT_AGREE_MM, "a marker lifted by two colour cameras to points farther apart "
                                                 "is not used in that frame", min=0.0, min_open=True)
    start: str = option(START, "where each frame's fit starts: template (posed by the frame's markers) or "
                               "previous (the previous frame's result; the frame's articulated shape stays the rest "
                               "shape)", choices=("template", "previous"))
    stiffness: tuple[float, ...] = option((20.0, 2.0), "ARAP weight of each round's first and last iteration "
                                                       "(decreased geometrically between them), the neutral "
                                                       "template the rest shape", min=0.0, min_open=True)
    articulated_stiffness: tuple[float, ...] = option((400.0, 40.0), "the same, the frame's articulated shape the "
                                                                     "rest shape (articulate)", min=0.0, min_open=True)
    noise_reference_mm: float | None = option(0.25, "the surface noise at which the stiffnesses apply: each frame's "
                                                    "are scaled by the square of its own noise (the two pods' RMS "
                                                    "separation where they overlap, from its surfaces/<frame>.json) "
                                                    "over this, within 1/4 and 16 (none: unscaled)",
                                              min=0.0, min_open=True)

    articulate: bool = option(True, "a frame posed by its markers gets the template's jaw and lip modes fitted to "
                                    "it, and that posture is the dense fit's rest shape and, unless start=previous, "
                                    "its start (registration.articulate; a template of lipcap template carries them)")
    refine_pose: bool = option(True, "refine each frame's head pose on the skull's seen skin as well as its markers "
                                     "before the jaw and lip modes are fitted (registration.pose)")
    pose_surface_weight: float = option(100.0, "in that refinement, the weight of the skin's mean squared distance to "
                                               "the surface against the skull markers' (the markers still hold what "
                                               "the surface leaves free)", min=0.0)
    solver_tolerance: float = option(1e-6, "relative residual at which each iteration's linear solve stops "
                                           "(from 1e-7 to 1e-6 vertices move by at most 0.035 mm, RMS 0.008 mm, "
                                           "for 43% fewer conjugate-gradient steps)", min=0.0, min_open=True,
                                     max=1e-2)
    articulation_bound: float = option(8.0, "largest magnitude of a lip mode's coefficient in that fit (the mode's "
                                            "unit: mm of closure, protrusion, ...)", min=0.0, min_open=True)

    def check(self) -> None:
        for name in ("stiffness", "articulated_stiffness"):
            if len(getattr(self, name)) != 2:
                raise ValueError(f"option {name} = {list(getattr(self, name))}: must be two numbers, start and end")
