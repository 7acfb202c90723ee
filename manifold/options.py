"""The options of the manifold stage (:mod:`lipcap.options`): one frozen dataclass per step.

:class:`ManifoldOptions` holds every setting of
:class:`manifold.model.ManifoldModel` (``lipcap manifold build``), with the
settings of each distinct step as sub-options, addressed by a dotted path:
``pca.n_components`` (the out-of-core PCA, X), ``task_space.dims`` (the PCA
of the distance matrix, Y), ``states.n_states`` (the K-means states and
their graph), ``markov.n_states`` (the Markov states synthesis walks) and
``phases.neighbors`` (the per-frame tangent space and the four-way phase).
The defaults are the production settings (the paper's, where it gives one).
"""

from __future__ import annotations

from dataclasses import dataclass

from lipcap.options import Options, option

__all__ = ["PCA_METHODS", "TASK_SPACE_METHODS", "PcaOptions", "TaskSpaceOptions", "StateOptions", "MarkovOptions",
           "PhaseOptions", "ManifoldOptions"]

#: Out-of-core PCA: randomized block subspace iteration, or the EM algorithm for PCA (Roweis 1998).
PCA_METHODS = ("subspace", "em")
#: The task space: PCA of the rows of D (the paper's wording), or classical MDS of D squared.
TASK_SPACE_METHODS = ("pca", "mds")


@dataclass(frozen=True)
class PcaOptions(Options):
    """Settings of the PCA of the stabilised frames (:mod:`manifold.empca`): the X coordinates."""

    n_components: int = option(100, "X components computed (100, as the paper)", min=1)
    method: str = option("subspace", "out-of-core PCA: subspace (randomized block subspace iteration) or em "
                                     "(EM-PCA, Roweis 1998)", choices=PCA_METHODS)
    oversamples: int = option(20, "subspace: extra directions iterated beside the components", min=0, max=1000)
    x_fraction: float = option(0.99, "X components in G: those holding this fraction of the recovered variance "
                                     "(0.99, as the paper)", min=0.0, min_open=True, max=1.0)
    n_x: int | None = option(None, "X components in G (none: from x_fraction)", min=1)

    def check(self) -> None:
        if self.n_x is not None and self.n_x > self.n_components:
            raise ValueError(f"option n_x = {self.n_x}: must be at most n_components = {self.n_components}")


@dataclass(frozen=True)
class TaskSpaceOptions(Options):
    """Settings of the task space Y (:class:`manifold.distance.TaskSpace`)."""

    dims: int = option(10, "task-space dimensions kept", min=1, max=1000)
    method: str = option("pca", "pca (PCA of the rows of D, the paper's) or mds (classical MDS of D squared)",
                         choices=TASK_SPACE_METHODS)
    landmarks: int | None = option(None, "distances to this many random training frames only, more than dims "
                                         "(scales past an n x n matrix; none: all frames up to exact_max_frames)",
                                   min=1)
    exact_max_frames: int = option(40000, "most training frames of the exact n x n distance matrix (held in RAM, "
                                          "float32); past it, with landmarks none, the landmark route is taken "
                                          "with auto_landmarks", min=1)
    auto_landmarks: int = option(3000, "landmarks of the route taken past exact_max_frames", min=1)

    def check(self) -> None:
        for name in ("landmarks", "auto_landmarks"):
            v = getattr(self, name)
            if v is not None and v <= self.dims:
                raise ValueError(f"option {name} = {v}: must exceed dims = {self.dims}")

    def route(self, n_frames: int) -> tuple[str, int | None]:
        """``("exact", None)`` or ``("landmarks", M)``: the task space's route for ``n_frames`` training frames."""
        if self.landmarks is not None:
            return ("landmarks", int(self.landmarks)) if self.landmarks < n_frames else ("exact", None)
        if n_frames > self.exact_max_frames:
            return ("landmarks", int(min(self.auto_landmarks, n_frames)))
        return ("exact", None)


@dataclass(frozen=True)
class StateOptions(Options):
    """Settings of the K-means states and their directed transition graph (:mod:`manifold.states`)."""

    n_states: int = option(200, "K-means states (200, as the paper's figures)", min=1)
    dims: int = option(3, "leading task-space dimensions of the states, the global S, V and the zero-velocity "
                          "plane (3, as the paper's figures)", min=1)
    minibatch_frames: int = option(40000, "past this many training frames, the K-means of the states and of the "
                                          "Markov states is scikit-learn's MiniBatchKMeans (else KMeans, Lloyd)",
                                   min=1)
    minibatch_size: int = option(8192, "MiniBatchKMeans: frames per mini-batch", min=1)

    def kmeans(self, n_frames: int) -> str:
        """``"full"`` (KMeans) or ``"minibatch"`` (MiniBatchKMeans) for ``n_frames`` training frames."""
        return "minibatch" if n_frames > self.minibatch_frames else "full"


@dataclass(frozen=True)
class MarkovOptions(Options):
    """Settings of the Markov states that synthesis walks (the paper's section 4.1).

    The paper asks that "each state is roughly 1/60th of a second slice in
    time"; the 200 states of its figures hold about 140 frames each at its
    scale, so a path on them dwells and then jumps. ``n_states`` none takes
    one state per ``frames_per_state`` training frames, at least
    ``states.n_states`` and at most ``max_states``.
    """

    n_states: int | None = option(None, "Markov states (none: auto, one per frames_per_state training frames, "
                                        "between states.n_states and max_states)", min=1)
    frames_per_state: int = option(7, "auto: training frames per Markov state", min=1)
    max_states: int = option(4000, "auto: most Markov states", min=1)
    dims: int = option(4, "leading task-space dimensions of the Markov states (4: the fourth separates frames "
                          "that pass one shape at different velocities)", min=1)


@dataclass(frozen=True)
class PhaseOptions(Options):
    """Settings of the per-frame tangent space and the four-way phase (:mod:`manifold.tangent`)."""

    dims: int | None = option(None, "leading task-space dimensions of the tangent space and the phases (none: all "
                                    "task_space.dims)", min=1)
    neighbors: int = option(60, "frames in each local tangent regression", min=2)


@dataclass(frozen=True)
class ManifoldOptions(Options):
    """Settings of :class:`manifold.model.ManifoldModel` (``lipcap manifold build``)."""

    pca: PcaOptions = option(PcaOptions, "the PCA of the stabilised frames (X)")
    task_space: TaskSpaceOptions = option(TaskSpaceOptions, "the task space (Y)")
    states: StateOptions = option(StateOptions, "the K-means states and their graph")
    markov: MarkovOptions = option(MarkovOptions, "the Markov states synthesis walks")
    phases: PhaseOptions = option(PhaseOptions, "the tangent space and the four-way phase")
    chunk_size: int = option(1024, "frames per block read from the sequences", min=1)
    block_rows: int = option(8192, "training frames per block task of the out-of-core steps (the landmark "
                                   "route's distances, covariance and projection; the PCA passes when an "
                                   "executor runs them)", min=1)
    scratch_dir: str | None = option(None, "folder for the build's out-of-core arrays (the landmark route's "
                                           "distances; a subfolder removed after the build; none: the system's "
                                           "temporary folder)")
    random_state: int | None = option(0, "random seed (none: a fresh one each run)", min=0)

    def check(self) -> None:
        n_y = self.task_space.dims
        for path, v in (("states.dims", self.states.dims), ("phases.dims", self.phases.dims)):
            if v is not None and v > n_y:
                raise ValueError(f"option {path} = {v}: must be at most task_space.dims = {n_y}")

    @property
    def tangent_dims(self) -> int:
        """The tangent space's dimensions: ``phases.dims``, or all ``task_space.dims``."""
        return self.phases.dims or self.task_space.dims

    def markov_shape(self, n_frames: int) -> tuple[int, int]:
        """``(K, d)``: the number of Markov states and their Y dimensions for ``n_frames`` training frames."""
        m = self.markov
        d = int(min(m.dims, self.task_space.dims))
        if m.n_states is None:
            K = int(min(m.max_states, max(self.states.n_states, n_frames // m.frames_per_state)))
            return min(K, n_frames), d
        return int(m.n_states), d


# model.json of models written before the options: "params" (the old keyword parameters) -> option path
LEGACY_PARAMS = {
    "n_components": "pca.n_components", "pca_method": "pca.method", "x_fraction": "pca.x_fraction", "n_x": "pca.n_x",
    "n_y": "task_space.dims", "method": "task_space.method", "landmarks": "task_space.landmarks",
    "n_states": "states.n_states", "state_dims": "states.dims", "markov_states": "markov.n_states",
    "markov_state_dims": "markov.dims", "tangent_dims": "phases.dims", "tangent_neighbors": "phases.neighbors",
    "chunk_size": "chunk_size", "random_state": "random_state",
}


def from_legacy_params(params: dict) -> ManifoldOptions:
    """The options of a ``model.json`` ``params`` entry (models written before the options).

    Raises
    ------
    ValueError
        An unknown parameter or a bad value, named.
    """
    values = {}
    for k, v in params.items():
        if k not in LEGACY_PARAMS:
            raise ValueError(f"unknown entry 'params.{k}'")
        values[LEGACY_PARAMS[k]] = None if k == "markov_states" and v == "auto" else v
    opts = ManifoldOptions()
    # the tangent dimensions were recorded resolved (all of n_y): none is the same model
    if values.get("phases.dims") is not None and values["phases.dims"] == values.get("task_space.dims", 10):
        values["phases.dims"] = None
    return opts.with_values(values)
