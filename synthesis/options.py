"""The options of the synthesis stage (:mod:`lipcap.options`): one frozen dataclass per step.

:class:`SynthOptions` holds every setting of
:class:`synthesis.synth.Synthesiser` and the pieces it builds
(``lipcap synth``, ``lipcap synth evaluate``, ``lipcap bench synth``), with
the settings of each distinct step as sub-options, addressed by a dotted
path: ``markov.smoothing`` (the transition model), ``viterbi.backend`` (the
state path through the targets), ``inverse.dims`` (the inverse maps back
to shapes), ``exemplars.bandwidth`` (the recorded movements of
``default``), ``context.max_frames`` (the targets' shapes given state and
phone), ``targets.min_instances`` (targets from phone labels alone) and
``durations.rate`` (the duration model of text input). The defaults are the
production settings, measured on the synthetic talker (docs/synthesis.md).
"""

from __future__ import annotations

from dataclasses import dataclass

from lipcap.durations import MAX_RATE, MIN_RATE
from lipcap.options import Options, option

__all__ = ["SYNTH_METHODS", "MESH_SOURCES", "MarkovOptions", "ViterbiOptions", "InverseOptions", "ExemplarOptions",
           "ContextOptions", "TargetOptions", "DurationOptions", "SynthOptions"]

#: Every synthesis method (:data:`synthesis.synth.METHODS` and :data:`synthesis.synth.EXTRA_METHODS`).
SYNTH_METHODS = ("default", "paper", "linear_y", "spline_y", "linear_x", "spline_x", "posterior", "linear_x_context")
#: How meshes are made from inverse-map weights: the weighted F^x through the PCA basis, or the weighted frames.
MESH_SOURCES = ("x", "frames")


@dataclass(frozen=True)
class MarkovOptions(Options):
    """Settings of the Markov model of the states (:class:`synthesis.markov.TransitionModel`)."""

    smoothing: float = option(0.05, "pseudo-count given to every plausible transition (0: plain relative "
                                     "frequencies; 0.05 beat 0.5 on the synthetic talker)", min=0.0)


@dataclass(frozen=True)
class ViterbiOptions(Options):
    """Settings of the most probable state path through the targets (:func:`synthesis.viterbi.chain_path`)."""

    backend: str = option("numba", "numba (compiled segments) or numpy (the NumPy forward pass): the same paths",
                          choices=("numba", "numpy"))
    free_ends: bool = option(True, "frames before the first and after the last target follow the most probable "
                                   "path (false: they hold the first / last target state)")


@dataclass(frozen=True)
class InverseOptions(Options):
    """Settings of the inverse maps from Y back to shapes (:mod:`synthesis.inverse`)."""

    dims: int = option(8, "dimensions of Y of the posterior method's inverse map", min=1, max=1000)
    neighbours: int | None = option(None, "training points combined per query by the posterior method's map "
                                          "(none: 2 x (dims + 1))", min=2)
    outside_neighbours: int = option(8, "nearest training points that map a point outside the paper's "
                                        "triangulation", min=4)
    ridge: float = option(1e-6, "ridge of the posterior method's constrained barycentric weights", min=0.0)
    min_weight: float = option(1e-3, "inverse-map weights below this are dropped and the rest renormalised",
                               min=0.0, max=0.5)
    paper_meshes: str = option("x", "meshes of paper, linear_y and spline_y: x (weighted F^x through the PCA "
                                    "basis) or frames (the weighted training frames, the paper's route)",
                               choices=MESH_SOURCES)
    posterior_meshes: str = option("x", "meshes of the posterior method: x or frames", choices=MESH_SOURCES)


@dataclass(frozen=True)
class ExemplarOptions(Options):
    """Settings of the recorded movements between targets (:class:`synthesis.exemplars.TransitionExemplars`)."""

    near_frames: int = option(800, "windows start in the states nearest the start target's, as many as hold "
                                   "about this many training frames", min=1)
    bandwidth: float = option(0.7, "kernel width in median distances between neighbouring state centres",
                              min=0.0, min_open=True)
    prior_weight: float = option(1.0, "weight, in windows, of the straight line between the targets", min=0.0)
    max_windows: int = option(64, "windows averaged per segment (the best weighted)", min=1)


@dataclass(frozen=True)
class ContextOptions(Options):
    """Settings of the targets' shapes given state and phone (:class:`synthesis.context_shapes.ContextShapes`)."""

    prior_weight: float = option(1.0, "weight, in frames, of the state's mean shape", min=0.0)
    max_frames: int = option(64, "frames averaged per target (the nearest to the state's centre)", min=1)


@dataclass(frozen=True)
class TargetOptions(Options):
    """Settings of the targets chosen from phone labels alone (:class:`synthesis.targets.PhoneTargetModel`)."""

    min_instances: int = option(3, "training instances a context level needs before it is used", min=1)
    max_candidates: int = option(48, "instances nearest the wanted duration that enter the medoid", min=1)
    shape_prior: float = option(3.0, "weight, in instances, of the coarser context level in a target's shape",
                                min=0.0)


@dataclass(frozen=True)
class DurationOptions(Options):
    """Settings of the duration model of text input (:func:`lipcap.durations.phone_durations`)."""

    rate: float = option(1.0, "speaking rate of text input (1: normal speed)", min=MIN_RATE, max=MAX_RATE)


@dataclass(frozen=True)
class SynthOptions(Options):
    """Settings of :class:`synthesis.synth.Synthesiser` (``lipcap synth``, ``lipcap synth evaluate``)."""

    method: str = option("default", "synthesis method (default: the project's best; paper: the paper's 3-D "
                                    "method)", choices=SYNTH_METHODS)
    smooth_sigma: float = option(1.0, "Gaussian smoothing of the state-path trajectory of paper and posterior "
                                      "over the state discretisation, frames (0: the paper as published)",
                                 min=0.0, max=100.0)
    markov: MarkovOptions = option(MarkovOptions, "the Markov model of the states")
    viterbi: ViterbiOptions = option(ViterbiOptions, "the state path through the targets")
    inverse: InverseOptions = option(InverseOptions, "the inverse maps from Y back to shapes")
    exemplars: ExemplarOptions = option(ExemplarOptions, "the recorded movements between targets (default)")
    context: ContextOptions = option(ContextOptions, "the targets' shapes given state and phone (default)")
    targets: TargetOptions = option(TargetOptions, "targets from phone labels alone")
    durations: DurationOptions = option(DurationOptions, "the duration model of text input")
