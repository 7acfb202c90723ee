"""Lip-motion synthesis: timed targets -> state path -> task-space trajectory -> meshes.

Methods (all take the same :class:`Targets`):

``paper``
    The paper's method (sections 4.1-4.2): the most probable fixed-length
    state path through the targets (:func:`synthesis.viterbi.chain_path`) on
    the model's Markov states (the manifold option ``markov.n_states``: fine enough
    that a state is about a frame's slice of motion, as the paper asks), the
    state centres along it as the trajectory in Y (smoothed over the
    discretisation by a one-frame Gaussian, ``smooth_sigma``), and the barycentric map on
    the Delaunay tetrahedralisation of the first three dimensions of Y back to
    ``F^x`` and to the stabilised training frames ``F``.
``default``
    Targets' shapes from their states *and* phones
    (:class:`synthesis.context_shapes.ContextShapes`: the training frames near
    the state spoken in the same phone), joined by the recorded movements
    between them (:class:`synthesis.exemplars.TransitionExemplars`): for each
    pair of consecutive targets, the kernel-weighted mean of the training
    windows of the same length that start near the first target's state and
    end near the second's, whose departure from its own chord is added to the
    straight line between the two targets' shapes (shrunk towards the line
    where few windows match). The state path and log-probability reported are
    the Viterbi path's (as for ``paper``).
``posterior``
    The posterior mean over *all* Markov paths through the targets
    (forward-backward, :func:`synthesis.viterbi.target_posteriors`) instead
    of the centres along the single best path, mapped back by the inverse map
    in more dimensions of Y (:class:`synthesis.inverse.NeighbourSimplexMap`).
``linear_y``, ``spline_y``
    Linear / cubic-spline interpolation of the targets' points in Y, mapped
    back by the paper's 3-D inverse map.
``linear_x``, ``spline_x``
    Linear / cubic-spline interpolation of the targets' own shapes in X
    (``F^x``, each state's mean), meshes ``mean + F^x @ components``.
``linear_x_context``
    Linear interpolation in X of the targets' shapes given state and phone
    (the ``default`` method's target shapes without its recorded movements:
    what each half of ``default`` contributes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from lipcap.errors import LipcapError
from synthesis.baselines import interpolate_targets
from synthesis.context_shapes import ContextShapes
from synthesis.exemplars import TransitionExemplars
from synthesis.inverse import DelaunayInverseMap, NeighbourSimplexMap, apply_weights
from synthesis.markov import TransitionModel
from synthesis.options import SYNTH_METHODS, SynthOptions
from synthesis.viterbi import chain_path, target_posteriors

__all__ = ["Synthesiser", "Targets", "SynthResult", "METHODS", "EXTRA_METHODS", "MESH_CHUNK_FRAMES"]

#: Frames of meshes built at a time when an utterance is streamed
#: (:meth:`Synthesiser.iter_meshes`): 2,048 frames of a 4,261-vertex face are 105 MB.
MESH_CHUNK_FRAMES = 2048

METHODS = SYNTH_METHODS[:6]
#: Further methods, evaluated on request.
EXTRA_METHODS = SYNTH_METHODS[6:]


@dataclass
class Targets:
    """Timed targets of an utterance.

    Attributes
    ----------
    frames : ndarray [m] int
        Strictly increasing target frames.
    states : ndarray [m] int
        The state each target must be in.
    labels : list of str
        The phone of each target: the ``default`` method takes each target's
        shape from the training frames of its state spoken in that phone
        (:class:`synthesis.context_shapes.ContextShapes`); plots and reports
        show them. An empty list (or ``None`` entries): no phone, the states'
        mean shapes.
    n_frames : int
        Length of the utterance in frames.
    x, y : ndarray [m, k], [m, dY], optional
        Each target's shape (``F^x``, all the model's components) and point
        in Y where the target's maker estimated them
        (:class:`synthesis.targets.PhoneTargetModel`: the mean over the
        training instances of the phone in its context); ``default`` uses
        them instead of its own estimate from state and phone (each of the
        two on its own; a column count other than the model's is an error).
    """

    frames: np.ndarray
    states: np.ndarray
    labels: list
    n_frames: int
    x: np.ndarray | None = None
    y: np.ndarray | None = None

    def __post_init__(self):
        self.frames = np.asarray(self.frames, np.int64).ravel()
        self.states = np.asarray(self.states, np.int64).ravel()
        if self.frames.size != self.states.size:
            raise LipcapError("targets: one state per target frame")
        if self.frames.size == 0:
            raise LipcapError("targets: empty utterance (no targets)")
        if np.any(np.diff(self.frames) <= 0):
            raise LipcapError("targets: target frames must be strictly increasing")
        if self.frames[0] < 0 or self.frames[-1] >= self.n_frames:
            raise LipcapError(f"targets: frames {self.frames[0]}..{self.frames[-1]} outside the utterance's {self.n_frames} frames")
        for name in ("x", "y"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, np.float64)
                if v.ndim != 2 or v.shape[0] != self.frames.size:
                    raise LipcapError(f"targets: {name} needs one row per target ({self.frames.size}), got shape {v.shape}")
                setattr(self, name, v)


@dataclass
class SynthResult:
    """One synthesised utterance.

    Attributes
    ----------
    method : str
    vertices : ndarray [n, V, 3] float32 or None
        Meshes, mm, in the model's stabilised face frame; ``None`` from
        ``synthesise(..., meshes=False)``, whose meshes
        :meth:`Synthesiser.iter_meshes` builds a block at a time.
    y : ndarray [n, dY] float32
        The synthesised task-space trajectory.
    fx : ndarray [n, k] float32
        The synthesised PCA parameters.
    states : ndarray [n] int32 or None
        The state path (state-path methods).
    log_probability : float
        Of the state path under the Markov model (NaN for interpolations).
    fallbacks : list of dict
        Targets that were out of reach (see :func:`synthesis.viterbi.chain_path`).
    """

    method: str
    vertices: np.ndarray
    y: np.ndarray
    fx: np.ndarray
    states: np.ndarray | None = None
    log_probability: float = float("nan")
    fallbacks: list = field(default_factory=list)
    #: How meshes are made from the trajectory: ``("x",)`` (from ``fx``) or
    #: ``("frames", indices, weights)`` (inverse-map weights of training frames).
    mesh_source: tuple = field(default=("x",), repr=False)


class Synthesiser:
    """Synthesise lip motion on a manifold model from timed targets.

    Parameters
    ----------
    options : SynthOptions, optional
        Every setting (:mod:`synthesis.options`; the production defaults
        when not given): the default ``method``, ``smooth_sigma`` (a Gaussian
        over the state discretisation of ``paper`` and ``posterior``: on the
        8-minute synthetic set one frame lowers the paper's Y error from 2.92
        to 2.62 and its lip vertex error from 1.16 to 1.14 mm; 0 is the
        paper's method as published), ``markov`` (the transition model's
        pseudo-count: 0.05 gave the paper's method a lower error than 0.5),
        ``viterbi`` (numba or NumPy passes: the same paths), ``inverse``
        (the inverse maps and how their meshes are made: from the weighted
        ``F^x`` through the PCA basis, or from the weighted stabilised
        training frames, the paper's route, which reads many more frames),
        ``exemplars``, ``context`` and ``targets`` (see their classes).

    Attributes
    ----------
    space_ : SynthesisSpace
    markov_ : TransitionModel
    state_y_ : ndarray [K, dY]
        Mean task-space point of each state (the trajectory of a state path).
    state_x_ : ndarray [K, k]
        Mean PCA parameters of each state (the target shapes of ``*_x``).

    References
    ----------
    The paper, section 4 ("Trajectory Synthesis").
    """

    def __init__(self, options: SynthOptions | None = None):
        if options is None:
            options = SynthOptions()
        if not isinstance(options, SynthOptions):
            raise TypeError(f"options: expected SynthOptions, got {type(options).__name__}")
        self.options = options

    def fit(self, space):
        """Build the Markov model and the state means of a :class:`SynthesisSpace`."""
        self.space_ = space
        self.markov_ = TransitionModel(smoothing=self.options.markov.smoothing).fit(
            space.labels, space.frame_sentence, n_states=space.n_states)
        self.state_y_ = space.state_means(space.Y)
        self.state_x_ = space.state_means(space.Fx)
        self._maps = {}
        return self

    # -- pieces ------------------------------------------------------------------------
    def inverse_map(self, kind: str):
        """The fitted inverse map ``"delaunay3"`` (paper) or ``"simplex"`` (default), built once."""
        if kind not in self._maps:
            Y, o = self.space_.Y, self.options.inverse
            if kind == "delaunay3":
                self._maps[kind] = DelaunayInverseMap(n_dims=3, n_outside=o.outside_neighbours).fit(Y)
            elif kind == "simplex":
                self._maps[kind] = NeighbourSimplexMap(n_dims=min(o.dims, Y.shape[1]), n_neighbours=o.neighbours,
                                                       ridge=o.ridge).fit(Y)
            else:
                raise ValueError(f"kind: {kind!r} is neither 'delaunay3' nor 'simplex'")
        return self._maps[kind]

    def exemplars(self):
        """The fitted :class:`TransitionExemplars` of the ``default`` method, built once."""
        if "exemplars" not in self._maps:
            o = self.options.exemplars
            self._maps["exemplars"] = TransitionExemplars(
                near_frames=o.near_frames, bandwidth=o.bandwidth, prior_weight=o.prior_weight,
                max_windows=o.max_windows).fit(self.space_, self.space_.centres)
        return self._maps["exemplars"]

    def context_shapes(self):
        """The fitted :class:`ContextShapes` (targets' shapes given state and phone), built once."""
        if "context" not in self._maps:
            o = self.options.context
            self._maps["context"] = ContextShapes(prior_weight=o.prior_weight, max_frames=o.max_frames).fit(
                self.space_, self.exemplars(), self.state_x_, self.state_y_)
        return self._maps["context"]

    def phone_targets(self):
        """The fitted :class:`PhoneTargetModel` (targets from phone labels alone, on this Markov model), built once."""
        if "targets" not in self._maps:
            from synthesis.targets import PhoneTargetModel  # here: synthesis.targets imports this module

            o = self.options.targets
            self._maps["targets"] = PhoneTargetModel(min_instances=o.min_instances, max_candidates=o.max_candidates,
                                                     shape_prior=o.shape_prior).fit(self.space_, self.markov_)
        return self._maps["targets"]

    def target_shapes(self, targets: Targets, context: bool = True):
        """``F^x`` and Y of every target: the targets' own (``targets.x``), else given state and phone (``context``), else the states' means."""
        k, dy = self.state_x_.shape[1], self.state_y_.shape[1]
        for name, v, want in (("x", targets.x, k), ("y", targets.y, dy)):
            if v is not None and v.shape[1] != want:
                raise LipcapError(f"targets: {name} has {v.shape[1]} columns, the model's {'F^x' if name == 'x' else 'Y'} has {want}")
        if context and targets.x is not None and targets.y is not None:  # the targets' own
            return targets.x, targets.y
        if context and self.space_.training_phones:
            x, y, _ = self.context_shapes().shapes(targets)
        else:
            x, y = self.state_x_[targets.states], self.state_y_[targets.states]
        if context:  # the targets' own shapes / points where they carry one of them
            x = x if targets.x is None else targets.x
            y = y if targets.y is None else targets.y
        return x, y

    def state_path(self, targets: Targets):
        """The most probable state path through the targets (:func:`chain_path`)."""
        return chain_path(self.markov_, targets.states, targets.frames, targets.n_frames,
                          backend=self.options.viterbi.backend, centres=self.state_y_[:, :3],
                          free_ends=self.options.viterbi.free_ends)

    def _map_back(self, y, kind, meshes="frames"):
        """``F^x`` of a trajectory in Y and how its meshes are made (see :attr:`SynthResult.mesh_source`)."""
        m = self.inverse_map(kind)
        idx, w, _ = m.weights(y)
        min_weight = self.options.inverse.min_weight
        if min_weight > 0:  # drop negligible contributions (fewer frames to read)
            w = np.where(w < min_weight, 0.0, w)
            w /= w.sum(axis=1, keepdims=True)
        fx = apply_weights(idx, w, self.space_.Fx).astype(np.float32)
        return fx, (("frames", idx, w) if meshes == "frames" else ("x",))

    def meshes(self, result: SynthResult, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Meshes [stop - start, V, 3] float32 of frames ``start:stop`` of a result's trajectory."""
        stop = result.fx.shape[0] if stop is None else stop
        if result.mesh_source[0] == "frames":
            _, idx, w = result.mesh_source
            return apply_weights(idx[start:stop], w[start:stop], self.space_.read_frames).astype(np.float32)
        return self.space_.meshes_from_x(result.fx[start:stop])

    def iter_meshes(self, result: SynthResult, chunk_frames: int | None = None):
        """Yield the meshes of a result a block of at most ``chunk_frames`` frames at a time.

        Memory is that of one block, not of the utterance; the blocks,
        concatenated, equal ``synthesise(..., meshes=True).vertices``.
        ``chunk_frames`` defaults to :data:`MESH_CHUNK_FRAMES`.
        """
        chunk_frames = int(chunk_frames or MESH_CHUNK_FRAMES)
        if result.vertices is not None:
            for a in range(0, result.vertices.shape[0], chunk_frames):
                yield result.vertices[a : a + chunk_frames]
            return
        n = result.fx.shape[0]
        for a in range(0, n, chunk_frames):
            yield self.meshes(result, a, min(n, a + chunk_frames))

    def _y_of_x(self, fx, verts=None):
        """Y of an X-trajectory through the model's transform (NaN without one): a report figure only.

        Without ``verts`` the meshes are built a block at a time, each with
        the neighbouring frames its velocities need.
        """
        n = fx.shape[0]
        chunk_frames = MESH_CHUNK_FRAMES
        y = np.full((n, self.space_.Y.shape[1]), np.nan, np.float32)
        if self.space_.transform is None:
            return y
        try:
            if verts is not None:
                return np.asarray(self.space_.transform(verts, [slice(0, n)]), np.float32)
            halo = 2  # velocities are first differences: one frame of context each side is enough
            for a in range(0, n, chunk_frames):
                b = min(n, a + chunk_frames)
                lo, hi = max(0, a - halo), min(n, b + halo)
                part = self.space_.transform(self.space_.meshes_from_x(fx[lo:hi]), [slice(0, hi - lo)])
                y[a:b] = np.asarray(part, np.float32)[a - lo : b - lo]
        except Exception:  # noqa: BLE001 - Y of an X-interpolation is a report figure only
            return np.full((n, self.space_.Y.shape[1]), np.nan, np.float32)
        return y

    # -- synthesis ---------------------------------------------------------------------
    def synthesise(self, targets: Targets, method: str | None = None, *, meshes: bool = True) -> SynthResult:
        """Synthesise one utterance.

        Parameters
        ----------
        targets : Targets
        method : one of :data:`METHODS` or :data:`EXTRA_METHODS`, optional
            ``options.method`` by default.
        meshes : bool, keyword-only
            Build the meshes of every frame (``vertices``); with ``False`` the
            result holds the trajectory only (``fx``, ``y``, states: a few
            numbers a frame) and :meth:`iter_meshes` builds its meshes block by
            block, so that a long utterance is never held as meshes.

        Returns
        -------
        SynthResult
        """
        res = self._trajectory(targets, self.options.method if method is None else method, meshes)
        if meshes and res.vertices is None:
            res.vertices = self.meshes(res)
        return res

    def _trajectory(self, targets: Targets, method: str, meshes: bool) -> SynthResult:
        if method not in METHODS + EXTRA_METHODS:
            raise ValueError(f"method: unknown synthesis method {method!r} (choose from "
                             f"{', '.join(METHODS + EXTRA_METHODS)})")
        K = self.markov_.n_states_
        if targets.states.min() < 0 or targets.states.max() >= K:
            raise LipcapError(f"targets name state {targets.states.max()}, the model has {K} states")
        n = targets.n_frames
        if method == "default":
            path = self.state_path(targets)
            tx, ty = self.target_shapes(targets)
            line_x = interpolate_targets(targets.frames, tx, n)
            line_y = interpolate_targets(targets.frames, ty, n)
            fx, y, matched = self.exemplars().trajectory(targets, line_x, line_y)
            res = SynthResult(method, None, y, fx, path.states.astype(np.int32), path.log_probability, path.fallbacks)
            res.matched_segments = matched
            return res
        if method in ("paper", "posterior"):
            path = self.state_path(targets)
            if method == "posterior":
                gamma = target_posteriors(self.markov_, targets.states, targets.frames, n)
                y = gamma @ self.state_y_
            else:
                y = self.state_y_[path.states]
            if self.options.smooth_sigma > 0:
                y = gaussian_filter1d(y, self.options.smooth_sigma, axis=0, mode="nearest")
            if method == "paper":
                fx, source = self._map_back(y, "delaunay3", self.options.inverse.paper_meshes)
            else:
                fx, source = self._map_back(y, "simplex", self.options.inverse.posterior_meshes)
            return SynthResult(method, None, y.astype(np.float32), fx, path.states.astype(np.int32),
                               path.log_probability, path.fallbacks, mesh_source=source)
        if method == "linear_x_context":
            tx, ty = self.target_shapes(targets)
            fx = interpolate_targets(targets.frames, tx, n).astype(np.float32)
            y = interpolate_targets(targets.frames, ty, n).astype(np.float32)
            return SynthResult(method, None, y, fx)
        kind = "linear" if method.startswith("linear") else "spline"
        if method.endswith("_y"):
            y = interpolate_targets(targets.frames, self.state_y_[targets.states], n, kind=kind)
            fx, source = self._map_back(y, "delaunay3", self.options.inverse.paper_meshes)
            return SynthResult(method, None, y.astype(np.float32), fx, mesh_source=source)
        fx = interpolate_targets(targets.frames, self.state_x_[targets.states], n, kind=kind).astype(np.float32)
        verts = self.space_.meshes_from_x(fx) if meshes else None
        return SynthResult(method, verts, self._y_of_x(fx, verts), fx)
