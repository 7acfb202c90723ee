"""The options of the capture stage: matching, fusion and reconstruction (:mod:`lipcap.options`).

:class:`MatchOptions` holds every setting of the speckle matcher
(:func:`capture.match.match_stereo`), :class:`SgbmOptions` those of the
OpenCV baseline, :class:`FuseOptions` those of the pods' fusion
(:mod:`capture.fuse`); :class:`ReconstructOptions` (``lipcap reconstruct``)
and :class:`DisparityOptions` (``lipcap disparity``) choose the method and
carry them as sub-options, addressed ``match.grow``, ``fuse.stride``. The
defaults are the production settings: both verbs match with the same ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from capture.photo import PhotoOptions
from capture.rectify import DEFAULT_VOLUME_MM
from lipcap.options import Options, option

__all__ = ["METHODS", "MatchOptions", "SgbmOptions", "FuseOptions", "DisparityOptions", "ReconstructOptions"]

#: The matching methods: lipcap's coarse-to-fine ZNCC with semi-global aggregation, and OpenCV StereoSGBM.
METHODS = ("zncc-sgm", "sgbm")


@dataclass(frozen=True)
class MatchOptions(Options):
    """Settings of :func:`capture.match.match_stereo` (see its module notes for the steps).

    The defaults are those of ``lipcap reconstruct``, measured on the sample
    rigs (docs/reconstruction.md): a 3x3 ZNCC window at the coarsest level
    (dense speckle needs no larger one, and a small one keeps obliquely seen
    cheeks: depth RMS 0.11 mm instead of 0.26 mm on the right pod) and at
    most 96 coarse disparities (1/4 resolution for the sample rigs: at 1/8
    the speckle of oblique cheeks blurs away); slanted windows grown into the
    holes from their neighbours' planes (the cheeks and the side of the nose:
    completeness 0.919 -> 0.951 at full size); then the row check, which
    drops the lips' opening bridged at the lips' depth (a few dozen pixels
    12-44 mm off made the RMS 0.333 mm on a seed-3 take) and so lets the
    growth accept more (half-window ZNCC 0.4, plane residual 1.5 px, ten
    passes).
    """

    levels: int | None = option(None, "pyramid levels below full resolution (none: as few as keep the coarse "
                                      "search within max_coarse_disparities)", min=0, max=8)
    max_coarse_disparities: int = option(96, "most disparities searched at the coarsest level when levels is none",
                                         min=1)
    coarse_radius: int = option(1, "ZNCC window half-size at the coarsest level, px", min=1, max=15)
    band: int = option(3, "integer search half-width around the upsampled disparity at finer levels, px", min=1, max=16)
    band_radius: int = option(3, "ZNCC window half-size at the finer levels, px", min=1, max=15)
    p1: float = option(0.1, "SGM penalty of a one-step disparity change (cost units, 1 - ZNCC)", min=0.0)
    p2: float = option(0.6, "SGM penalty of a larger disparity change (cost units; at least p1)", min=0.0)
    refine: bool = option(True, "Lucas-Kanade sub-pixel refinement (false: a parabola on the cost)")
    refine_sigma: float = option(2.0, "Gaussian window of the sub-pixel refinement, px", min=0.0, min_open=True,
                                 max=20.0)
    refine_iterations: int = option(5, "Lucas-Kanade iterations", min=1, max=100)
    lr_check: bool = option(True, "left-right consistency check (also of grown matches)")
    lr_tolerance: float = option(1.0, "largest left-right disagreement kept, px", min=0.0, min_open=True)
    lr_band: int | None = option(2, "search half-width of the right view's match around the forward-warped left "
                                    "disparity, px (none: band)", min=1, max=16)
    min_zncc: float = option(0.6, "lowest window ZNCC kept", min=-1.0, max=1.0)
    min_texture: float = option(1.0, "lowest standard deviation of the left image's window kept (grey levels)",
                                min=0.0)
    median_tolerance: float | None = option(1.0, "largest difference from the 3x3 median kept, px (none: no check)",
                                            min=0.0, min_open=True)
    speckle_size: int | None = option(None, "regions of at most this many pixels are removed (none: image "
                                            "pixels / 2000; 0: no removal)", min=0)
    crop_to_matches: bool = option(True, "after the coarsest level, work only around its matches (same result, "
                                         "less work)")
    grow: int = option(10, "passes of slanted-window growth into the holes (0: none)", min=0, max=100)
    grow_sigma: float = option(5.0, "Gaussian window of the neighbours' plane fit, px", min=0.0, min_open=True,
                               max=20.0)
    grow_tolerance: float = option(1.0, "largest distance of a grown match from its neighbours' plane, px",
                                   min=0.0, min_open=True)
    grow_max_residual: float = option(1.5, "largest weighted RMS distance of the neighbours from their plane, px",
                                      min=0.0, min_open=True)
    grow_side_zncc: float = option(0.4, "lowest ZNCC of a grown window's half away from its neighbours",
                                   min=-1.0, max=1.0)
    grow_iterations: int = option(6, "Lucas-Kanade iterations of a grown window (and of its left-right check)",
                                  min=1, max=100)
    grow_max_step: float | None = option(0.2, "a grown window whose last Lucas-Kanade step of the disparity is "
                                               "larger than this has not converged and is not kept, px (none: no "
                                               "check)", min=0.0, min_open=True)
    grow_tries: int | None = option(2, "windows tried at a hole pixel before growth gives it up (none: as "
                                          "often as new neighbours reach it)", min=1, max=100)
    grow_support: float | None = option(0.5, "lowest fraction of matched pixels in the square window around a grown "
                                             "match, or one where the prior had none (none: no check)",
                                        min=0.0, max=1.0)
    grow_support_window: int = option(9, "side of grow_support's window, px", min=3, max=51, odd=True)
    row_zncc: float | None = option(0.0, "drop a match whose own row correlates below this while its window "
                                         "reaches row_window_zncc (none: no row check)", min=-1.0, max=1.0)
    row_length: int = option(9, "width and height of the row check's window, px", min=3, max=31, odd=True)
    row_window_zncc: float = option(0.6, "window ZNCC above which the row check applies", min=-1.0, max=1.0)
    temporal_band: int | None = option(3, "with a prior (the previous frame's disparity): integer search half-width "
                                          "around it at full resolution, px (none: always the full search)",
                                       min=1, max=16)
    temporal_min_zncc: float = option(0.5, "a pixel whose best window ZNCC within the prior's band is below this "
                                           "(or at the band's edge) is searched fully", min=-1.0, max=1.0)
    temporal_tile: int = option(32, "the full search runs on square tiles of this side, px", min=8, max=512)
    temporal_tile_fraction: float = option(0.02, "a tile is searched fully when more than this fraction of its "
                                                 "pixels failed the prior's band", min=0.0, max=1.0)
    temporal_margin: int = option(8, "how far beyond the prior's matched region pixels are searched, px (new "
                                     "surface appearing at the edges)", min=0, max=256)

    def check(self) -> None:
        if self.p2 < self.p1:
            raise ValueError(f"option p2 = {self.p2}: must be at least p1 = {self.p1}")


@dataclass(frozen=True)
class SgbmOptions(Options):
    """Settings of the OpenCV StereoSGBM baseline (:func:`capture.sgbm.sgbm_disparity`)."""

    block_size: int = option(5, "odd matching block size, px (penalties follow OpenCV's sample: 8 and 32 x size^2)",
                             min=1, max=11, odd=True)


@dataclass(frozen=True)
class FuseOptions(Options):
    """Settings of the pods' meshing and fusion (:func:`capture.fuse.pod_surface`, :func:`capture.fuse.fuse_pods`)."""

    stride: int = option(2, "mesh grid step, px (2: vertices about 0.55 mm apart at 0.5 m for the sample rigs)",
                         min=1, max=64)
    cut_factor: float = option(5.0, "longest triangle edge in pixel footprints (5 keeps surfaces up to about 78 "
                                    "degrees of slant)", min=0.0, min_open=True)
    min_component_pixels: int | None = option(None, "valid regions of fewer pixels are dropped (none: image pixels "
                                                    "/ 400, at least 16)", min=1)
    same_surface_mm: float = option(2.0, "largest depth difference of one surface seen by both pods, mm",
                                    min=0.0, min_open=True)
    outlier_neighbours: int = option(8, "neighbours of the statistical outlier removal", min=1, max=1000)
    outlier_std: float = option(3.0, "standard deviations beyond which a vertex is an outlier", min=0.0,
                                min_open=True)


@dataclass(frozen=True)
class DisparityOptions(Options):
    """Settings of ``lipcap disparity``: the matching step of ``lipcap reconstruct`` alone, or census-sgm.

    ``census-sgm`` (:func:`capture.photo.match_photograph`: AD-census cost,
    8-path SGM, occlusion-aware fills) is for ordinary photographs and is
    not a method of ``lipcap reconstruct``: its fills would invent surface
    where the face's speckle is absent, and it is several times slower (docs/reconstruction.md).
    """

    #: the methods: lipcap reconstruct's two (the module's METHODS) and census-sgm, for photographs
    METHODS: ClassVar[tuple] = METHODS + ("census-sgm",)

    method: str = option("zncc-sgm", "matcher: zncc-sgm (coarse-to-fine ZNCC + SGM + Lucas-Kanade), sgbm "
                                     "(OpenCV StereoSGBM) or census-sgm (AD-census, 8-path SGM, occlusion-aware "
                                     "fills: for photographs)", choices=METHODS)  # the class's own METHODS
    match: MatchOptions = option(MatchOptions, "the zncc-sgm matcher")
    sgbm: SgbmOptions = option(SgbmOptions, "the sgbm matcher")
    photo: PhotoOptions = option(PhotoOptions, "the census-sgm matcher")


@dataclass(frozen=True)
class ReconstructOptions(Options):
    """Settings of ``lipcap reconstruct`` (:func:`capture.reconstruct.reconstruct_take`)."""

    method: str = option("zncc-sgm", "matcher: zncc-sgm (coarse-to-fine ZNCC + SGM + Lucas-Kanade) or sgbm "
                                     "(OpenCV StereoSGBM)", choices=METHODS)
    grazing_limit_deg: float | None = option(85.0, "drop surface seen more obliquely than this from the line of "
                                                   "sight, degrees (none: keep all)", min=0.0, min_open=True, max=90.0)
    half_window_zncc: float | None = option(-0.05, "zncc-sgm: drop a match whose window's upper or lower half "
                                                   "correlates below this (none: no check)", min=-1.0, max=1.0)
    opening_depth_mm: float | None = option(3.0, "zncc-sgm: drop a match that the pod's colour camera sees in the "
                                                 "mouth's opening, less than this behind the lips' depth there, mm "
                                                 "(none: no check; a pod without a colour camera is not checked)",
                                            min=0.0, min_open=True)
    opening_lip_hue: float | None = option(None, "pseudo-hue R/(R+G) above which a colour pixel is lip, for the "
                                                 "opening check (none: per image, three-class Otsu)",
                                           min=0.0, max=1.0)
    volume_mm: tuple[float, float, float] = option(tuple(DEFAULT_VOLUME_MM), "working volume W,H,D around the "
                                                   "rig's convergence point, mm; sets the disparity range",
                                                   min=0.0, min_open=True)
    match: MatchOptions = option(MatchOptions, "the zncc-sgm matcher")
    sgbm: SgbmOptions = option(SgbmOptions, "the sgbm matcher")
    fuse: FuseOptions = option(FuseOptions, "meshing and fusion of the pods")
    # off by default: on the fastest lip motion the prior's depth RMS is 7 % above the full search's,
    # for a 1.2x speed-up (docs/reconstruction.md, "Temporal prior")
    temporal_segment: int = option(1, "zncc-sgm: frames per segment; a segment's frames run in order, each "
                                      "searched around the previous one's disparity (match.temporal_band), its "
                                      "first frame and any frame after a gap searched fully; segments run in "
                                      "parallel (1, the default: every frame searched fully, each its own task; "
                                      "30: the temporal prior)", min=1)

    def uses_prior(self) -> bool:
        """Whether frames are matched from the previous frame's disparities (``zncc-sgm``, a band, segments)."""
        return self.method == "zncc-sgm" and self.match.temporal_band is not None and self.temporal_segment > 1

    def checks_opening(self) -> bool:
        """Whether matches are checked against the mouth's opening in the pods' colour cameras."""
        return self.method == "zncc-sgm" and self.opening_depth_mm is not None

    def matching(self) -> DisparityOptions:
        """The matching step's options (what ``lipcap disparity`` runs with)."""
        return DisparityOptions(method=self.method, match=self.match, sgbm=self.sgbm)
