"""The visual speech manifold as one fitted, saveable estimator.

:class:`ManifoldModel` chains the steps of the paper's sections 3.1-3.3 and 5:
rigid stabilisation, PCA of the frames (X), shape+velocity matrix G, PCA of
its distance matrix (the task space Y), K-means states and their directed
transition graph, the local tangent space with the four-way phase of every
frame, and the phone mid-point clusters.

It is saved as a folder of ``.npy`` arrays and ``model.json`` (never a
pickle) that holds everything synthesis and the viewer read: the folder is
self-contained and relocatable. The training sequences' paths are recorded
as provenance only; the training frames are rebuilt from their X
coordinates (``mean_ + Fx_ @ components_``) and the training phone labels
are stored in the model at build time.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from lipcap.atomic import atomic_dir, save_json, save_npy
from lipcap.errors import LipcapError
from lipcap.meshseq import MeshSequence
from lipcap.phones import Phone

from .distance import TaskSpace
from .empca import FirstPowerStep, em_pca, subspace_pca
from .gmatrix import GScaling, n_holding, sentence_velocities
from .options import ManifoldOptions
from .phones import bilabial_comparison, phone_clusters, phone_midpoints
from .schema import check_model_folder, model_options, read_model_json
from .stabilise import StabilisedFrames, apply_rigid, kabsch
from .states import fit_states, geodesic_distances, transition_counts
from .tangent import classify_phases, frame_tangents, global_directions, local_tangents

__all__ = ["ManifoldModel", "FORMAT", "VERSION"]

FORMAT = "lipcap-manifold"
#: Version 2: self-contained (training phone labels stored, Markov states required, sources provenance only).
VERSION = 2
ARTEFACT = "manifold model"  # the kind recorded in the folder's manifest


# arrays saved as <name>.npy (attribute name without the trailing underscore)
_ARRAYS = (
    "mean_", "components_", "explained_variance_", "explained_variance_ratio_", "Fx_", "mu_", "mu_vel_",
    "Y_", "y_variance_ratio_", "y_eigenvalues_", "labels_", "centers_", "transition_counts_", "adjacency_",
    "frame_sentence_", "faces_", "rigid_R_", "rigid_t_", "stabilise_residual_mm_", "reference_",
    "s_", "v_", "state_s_", "state_v_", "phases_", "opening_weights_", "phone_frames_", "ts_reference_", "ts_centre_", "ts_basis_", "ts_landmarks_",
    "markov_labels_", "markov_centers_", "training_phone_sentence_", "training_phone_times_",
)


def _open(seq):
    return seq if isinstance(seq, MeshSequence) else MeshSequence(seq)


class _TaskBlocks:
    """The PCA passes over the stabilised frames as block tasks (:mod:`manifold.blocks`) on an executor.

    The rigid transforms, the mean and each pass's basis are written to
    ``folder`` and named by absolute path; every task reads its frames from
    the sequences' files itself.
    """

    def __init__(self, src, folder, block_rows, executor, progress):
        from . import blocks as bk

        self.bk, self.folder, self.executor, self.progress = bk, Path(folder), executor, progress
        self.n = src.n_frames
        self.spans = bk.row_blocks(src.n_frames, block_rows)
        self.base = {
            "sequences": [str(Path(s.path).resolve()) for s in src.sequences],
            "offsets": [int(o) for o in src.offsets],
            "R": bk.save_block_input(folder, "rigid_R", src.R_),
            "t": bk.save_block_input(folder, "rigid_t", src.t_),
            # the same float32-rounded mean as StabilisedFrames.chunks, so both paths centre alike
            "mean": bk.save_block_input(folder, "mean", src.mean_.astype(np.float32).astype(np.float64)),
        }

    def _tasks(self, C_path, **extra):
        return [dict(self.base, C=C_path, start=a, stop=b, **extra) for a, b in self.spans]

    def pass_products(self, C32, sum_squares):
        C_path = self.bk.save_block_input(self.folder, "basis", np.asarray(C32, np.float32))
        parts = self.bk.run_blocks(self.bk.pca_pass_block, self._tasks(C_path, sum_squares=bool(sum_squares)),
                                   executor=self.executor, desc="pca pass", progress=self.progress)
        S = np.zeros((C32.shape[0], C32.shape[1]))
        Z = np.empty((self.n, C32.shape[1]), np.float32)
        ss = 0.0
        for (a, b), (Sb, Zb, ssb) in zip(self.spans, parts):
            S += Sb
            Z[a:b] = Zb
            ss += ssb
        return S, ss, Z

    def project(self, C):
        C_path = self.bk.save_block_input(self.folder, "basis64", np.asarray(C, np.float64))
        parts = self.bk.run_blocks(self.bk.pca_project_block, self._tasks(C_path), executor=self.executor,
                                   desc="pca: project", progress=self.progress)
        return np.concatenate(parts) if parts else np.zeros((0, C.shape[1]))


class ManifoldModel:
    """The visual speech manifold of registered mesh sequences.

    Parameters
    ----------
    options : ManifoldOptions, optional
        Every setting of the steps (:mod:`manifold.options`; the production
        defaults when not given): ``pca``, ``task_space``, ``states``,
        ``markov``, ``phases``, ``chunk_size`` and ``random_state``. They are
        recorded in ``model.json`` (``options``) and read back by :meth:`load`.
    progress : bool
        tqdm progress bars.
    executor : concurrent.futures.Executor, optional
        Runs the block tasks of the out-of-core steps (:mod:`manifold.blocks`:
        the landmark route's distances, covariance and projection, and the
        PCA passes over the frames), e.g. a Dask client's executor; by
        default they run in this process (their products are BLAS-bound and
        already use every core).

    Attributes
    ----------
    options : ManifoldOptions
    See ``docs/manifold.md`` for the learned state: ``mean_``, ``components_``, ``explained_variance_``,
    ``explained_variance_ratio_``, ``n_x_``, ``Fx_``, ``alpha_``, ``beta_``,
    ``mu_``, ``mu_vel_``, ``Y_``, ``y_variance_ratio_``, ``labels_``,
    ``centers_``, ``transition_counts_``, ``adjacency_``, ``frame_sentence_``,
    ``sentence_ids_``, ``sources_`` (provenance only), ``faces_``, ``groups_``, ``n_vertices_``,
    ``markov_labels_``, ``markov_centers_``, ``training_phone_sentence_``,
    ``training_phone_times_``, ``training_phone_labels_``, ``reference_``,
    ``s_``, ``v_``, ``S_``, ``V_``, ``phases_``, ``phone_midpoints_``,
    ``phone_means_``, ``phone_covariances_``, ``bilabial_``, ``timings_``.
    """

    def __init__(self, options: ManifoldOptions | None = None, *, progress: bool = False, executor=None):
        if options is None:
            options = ManifoldOptions()
        if not isinstance(options, ManifoldOptions):
            raise TypeError(f"options: expected ManifoldOptions, got {type(options).__name__}")
        self.options = options
        self.progress = bool(progress)
        self.executor = executor

    # shorthands for the settings the steps read most
    @property
    def n_y(self) -> int:
        """Task-space dimensions (``options.task_space.dims``)."""
        return self.options.task_space.dims

    @property
    def state_dims(self) -> int:
        """Y dimensions of the K-means states (``options.states.dims``)."""
        return self.options.states.dims

    @property
    def tangent_dims(self) -> int:
        """Y dimensions of the tangent space and the phases (``options.phases.dims``, or all)."""
        return self.options.tangent_dims

    # -- fitting ----------------------------------------------------------------------
    def _check_data(self, n_frames):
        """What the options ask of the training frames (the options check themselves)."""
        o = self.options
        if n_frames < o.states.n_states:
            raise LipcapError(f"the training sequences hold {n_frames} frames, fewer than the {o.states.n_states} "
                              f"states asked for; use fewer states (option states.n_states)")
        if o.markov.n_states is not None and o.markov.n_states > n_frames:
            raise LipcapError(f"the training sequences hold {n_frames} frames, fewer than the {o.markov.n_states} "
                              f"Markov states asked for; use fewer (option markov.n_states, or none for auto)")

    def fit(self, sequences, y=None):
        """Build the manifold from one or more mesh sequences (paths or :class:`MeshSequence`).

        Every sequence's sentences stay separate: no velocity and no state
        transition crosses a sentence (or a sequence) boundary. The phone
        labels of every sentence are stored in the model.
        """
        if isinstance(sequences, (str, Path)) or hasattr(sequences, "vertices"):
            sequences = [sequences]
        seqs = [_open(s) for s in sequences]
        self._check_data(sum(s.n_frames for s in seqs))
        _check_scratch(self.options.scratch_dir)  # before hours of work, not at the step that needs it
        self.timings_ = {}
        with self._step("stabilise"):
            src, first = self._fit_stabilisation(seqs)
        self._record_sequences(seqs, src)
        with self._step("pca"):
            Fx = self._fit_pca(src, first)
        with self._step("g_matrix"):
            Fv = sentence_velocities(Fx[:, : self.n_x_], self.frame_sentence_)
            self._scaling = GScaling(self.n_x_).fit(Fx, Fv)
            self.alpha_, self.beta_ = float(self._scaling.alpha_), float(self._scaling.beta_)
            self.mu_, self.mu_vel_ = self._scaling.mu_, self._scaling.mu_vel_
            G = self._scaling.transform(Fx, Fv)
        del Fx
        with self._step("task_space"):
            self._fit_task_space(G)
        del G
        with self._step("states"):
            self._fit_states()
        with self._step("markov_states"):
            self._fit_markov_states()
        with self._step("tangent"):
            self._fit_tangents()
        with self._step("phones"):
            frames, labels = phone_midpoints(seqs, [r["start"] for r in self.sources_])
            self.phone_frames_ = frames
            self.phone_labels_ = list(labels)
            self._set_phone_stats()
        self.timings_["total"] = float(sum(self.timings_.values()))
        return self

    @contextlib.contextmanager
    def _step(self, name):
        t0 = time.perf_counter()
        yield
        self.timings_[name] = time.perf_counter() - t0

    def _fit_stabilisation(self, seqs):
        """Rigid stabilisation of every frame onto the ``upper_face`` reference (and the PCA's first power step)."""
        src = StabilisedFrames(seqs, group="upper_face")  # checks the topologies
        for q in seqs:  # before the long pass: synthesis needs the phones of the training sentences
            if not any(q.phones(s.id) for s in q.sentences):
                raise LipcapError(f"{q.path}: no phone labels in any sentence (phones/ is empty); label the take's "
                                  f"sentences (TAKE/phones/<sentence>.phn or .TextGrid) and register it again, or give "
                                  f"a labelled mesh sequence")
        first = None
        o = self.options
        if o.pca.method == "subspace":
            # the first power step of the PCA shares the stabilisation pass
            first = FirstPowerStep(src.n_features, min(o.pca.n_components + o.pca.oversamples, src.n_frames,
                                                                src.n_features), random_state=o.random_state)
        src.fit(chunk_size=o.chunk_size, progress=self.progress, on_block=first)
        self.n_vertices_ = int(src.n_vertices)
        self.reference_ = src.reference_
        self.rigid_R_, self.rigid_t_ = src.R_, src.t_
        self.stabilise_residual_mm_ = src.residual_mm_
        self.mean_ = src.mean_
        return src, first

    def _record_sequences(self, seqs, src):
        """Topology, provenance, sentences and the timed phone labels of every sentence."""
        self.faces_ = np.asarray(seqs[0].faces, np.int32)
        self.groups_ = {k: np.asarray(v, np.int64) for k, v in seqs[0].groups.items()}
        # provenance only (model.json "sources"): nothing reads the training sequences back
        self.sources_ = [{"path": str(Path(r.path).resolve()), "start": r.start, "stop": r.stop} for r in src.sources()]
        self.fps_ = float(seqs[0].fps)
        # sentences: ids unique across sequences (prefixed with the sequence index on a clash)
        ids = [s.id for q in seqs for s in q.sentences]
        clash = len(set(ids)) != len(ids)
        self.sentence_ids_ = [f"{k}:{s.id}" if clash else s.id for k, q in enumerate(seqs) for s in q.sentences]
        fs, base = [], 0
        sent, times, labels = [], [], []
        for q in seqs:
            fs.append(np.asarray(q.frame_sentence, np.int64) + base)
            for j, s in enumerate(q.sentences):
                for ph in (q.phones(s.id) if s.frames else ()):  # a sentence without frames has no phones to place
                    sent.append(base + j)
                    times.append((ph.start, ph.end))
                    labels.append(ph.label)
            base += len(q.sentences)
        self.frame_sentence_ = np.concatenate(fs).astype(np.int32)
        self.training_phone_sentence_ = np.asarray(sent, np.int32)
        self.training_phone_times_ = np.asarray(times, np.float64).reshape(-1, 2)
        self.training_phone_labels_ = labels

    def _fit_pca(self, src, first):
        """PCA of the stabilised frames; returns their X coordinates (float64 [N, k])."""
        if self.executor is None:
            return self._fit_pca_on(src, first, None)
        import shutil
        import tempfile

        if self.options.scratch_dir is not None:
            Path(self.options.scratch_dir).mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix="lipcap-pca-", dir=self.options.scratch_dir)).resolve()
        try:
            return self._fit_pca_on(src, first, _TaskBlocks(src, tmp, self.options.block_rows, self.executor,
                                                            self.progress))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def _fit_pca_on(self, src, first, tasks):
        o = self.options.pca
        chunk, seed = self.options.chunk_size, self.options.random_state

        def blocks():
            return src.chunks(chunk, centred=True)

        blocks.n_samples, blocks.n_features = src.n_frames, src.n_features
        if tasks is not None:  # the passes run as block tasks on the executor
            blocks.pass_products, blocks.project = tasks.pass_products, tasks.project
        exact = int(o.n_x) if o.n_x else o.x_fraction
        if o.method == "subspace":
            res = subspace_pca(blocks, o.n_components, oversamples=o.oversamples, start=first.result(src.mean_),
                               exact=exact, random_state=seed, progress=self.progress)
        else:
            res = em_pca(blocks, o.n_components, exact=exact, random_state=seed, progress=self.progress)
        comps = res.components
        Fx = res.projections
        self.pca_iterations_ = int(res.n_iter)
        self.pca_converged_ = bool(res.converged)
        # orient the first component so that it grows as the lips open
        if self._opening_sign(comps[0], np.sqrt(res.explained_variance[0])) < 0:
            comps[0] *= -1
            Fx[:, 0] *= -1
        self.components_ = comps
        self.explained_variance_ = res.explained_variance
        self.total_variance_ = float(res.total_variance)
        self.explained_variance_ratio_ = res.explained_variance / max(res.total_variance, 1e-300)
        self.recovered_variance_ratio_ = res.explained_variance / max(res.explained_variance.sum(), 1e-300)
        self.n_x_ = int(o.n_x) if o.n_x else n_holding(res.explained_variance, o.x_fraction)
        self.n_x_ = max(1, min(self.n_x_, comps.shape[0]))
        self.Fx_ = Fx.astype(np.float32)
        return Fx

    def _fit_task_space(self, G):
        o = self.options
        # past task_space.exact_max_frames the n x n matrix would not fit: the landmark route, out of core
        _, landmarks = o.task_space.route(G.shape[0])
        self._ts = TaskSpace(o.task_space.dims, method=o.task_space.method, landmarks=landmarks,
                             block_rows=o.block_rows, scratch_dir=o.scratch_dir, executor=self.executor,
                             random_state=o.random_state, progress=self.progress).fit(G)
        self.Y_ = self._ts.Y_
        self.y_eigenvalues_ = self._ts.eigenvalues_
        self.y_variance_ratio_ = self._ts.explained_variance_ratio_
        self.y_recovered_ratio_ = self._ts.eigenvalues_ / max(self._ts.eigenvalues_.sum(), 1e-300)

    def _kmeans(self, Y, K):
        o = self.options.states
        return fit_states(Y, K, random_state=self.options.random_state, method=self.kmeans_method_,
                          batch_size=o.minibatch_size)

    def _fit_states(self):
        Yd = self.Y_[:, : self.state_dims].astype(np.float64)
        K = self.options.states.n_states
        self.kmeans_method_ = self.options.states.kmeans(Yd.shape[0])
        self.labels_, self.centers_ = self._kmeans(Yd, K)
        self.transition_counts_ = transition_counts(self.labels_, self.frame_sentence_, K)
        self.adjacency_ = (self.transition_counts_ > 0).astype(np.int8)

    def _fit_markov_states(self):
        K, dm = self.markov_shape(self.Y_.shape[0])
        if K == self.options.states.n_states and dm == self.state_dims:
            self.markov_labels_, self.markov_centers_ = self.labels_, self.centers_
        else:
            self.markov_labels_, self.markov_centers_ = self._kmeans(self.Y_[:, :dm].astype(np.float64), K)

    def _fit_tangents(self):
        Yd = self.Y_[:, : self.state_dims].astype(np.float64)
        self.opening_weights_ = self._opening_weights()
        shape, vel = self.opening_coordinates(self.Fx_)
        Yt = self.Y_[:, : self.tangent_dims].astype(np.float64)
        self.s_, self.v_ = frame_tangents(Yt, shape, vel, n_neighbors=self.options.phases.neighbors)
        self.state_s_, self.state_v_ = local_tangents(Yd, shape, vel, self.labels_, self.centers_)
        gd = global_directions(Yd, shape, vel)
        self.S_, self.V_ = gd["S"], gd["V"]
        self.zero_velocity_plane_ = {"normal": gd["plane_normal"], "offset": gd["plane_offset"]}
        self.direction_r2_ = {"shape": gd["shape_r2"], "velocity": gd["velocity_r2"]}
        self.phases_ = classify_phases(Yt, self.frame_sentence_, self.s_, self.v_)

    def training_phones(self) -> list:
        """The stored phone labels of the training sentences.

        Returns
        -------
        list of (int, list of Phone)
            For each training sentence with labels, in order: its first
            training frame and its phones (seconds from that frame).
        """
        fs = self.frame_sentence_
        out = []
        for si in np.unique(self.training_phone_sentence_):
            rows = np.flatnonzero(self.training_phone_sentence_ == si)
            start = int(np.searchsorted(fs, si, side="left"))
            out.append((start, [Phone(float(self.training_phone_times_[r, 0]), float(self.training_phone_times_[r, 1]),
                                      self.training_phone_labels_[r]) for r in rows]))
        return out

    def _set_phone_stats(self):
        d = self.state_dims
        Yd = self.Y_[:, :d]
        cl = phone_clusters(Yd, self.phone_frames_, self.phone_labels_)
        self.phone_midpoints_ = list(zip(self.phone_frames_.tolist(), self.phone_labels_))
        self.phone_counts_ = {k: v["count"] for k, v in cl.items()}
        self.phone_means_ = {k: v["mean"] for k, v in cl.items()}
        self.phone_covariances_ = {k: v["cov"] for k, v in cl.items()}
        self.bilabial_ = bilabial_comparison(Yd, self.phone_frames_, self.phone_labels_, self.phases_, self.S_, self.V_)

    def _midline_inner_lips(self):
        """Inner-lip vertices near the midline, split into upper and lower (mean shape)."""
        g = self.groups_.get("inner_lips")
        if g is None or g.size < 2:
            return None
        m = self.mean_.reshape(-1, 3)[g]
        cx, cy = m[:, 0].mean(), m[:, 1].mean()
        half = max(np.abs(m[:, 0] - cx).max(), 1e-9)
        mid = np.abs(m[:, 0] - cx) <= 0.5 * half
        up, lo = g[mid & (m[:, 1] > cy)], g[mid & (m[:, 1] < cy)]
        if up.size == 0 or lo.size == 0:
            return None
        return up, lo

    def _opening_sign(self, comp, sd):
        """+1 if moving along ``comp`` opens the lips (the midline inner-lip gap grows)."""
        ul = self._midline_inner_lips()
        if ul is None:
            return 1.0
        c = comp.reshape(-1, 3)
        return 1.0 if c[ul[0], 1].mean() - c[ul[1], 1].mean() >= 0 else -1.0

    def _opening_weights(self):
        """Weights w [n_x] with ``Fx @ w`` the change of the midline inner-lip gap (mm)."""
        ul = self._midline_inner_lips()
        w = np.zeros(self.n_x_)
        if ul is None:
            w[0] = 1.0
            return w
        c = self.components_[: self.n_x_].reshape(self.n_x_, -1, 3)
        return c[:, ul[0], 1].mean(1) - c[:, ul[1], 1].mean(1)

    def opening_coordinates(self, Fx, frame_sentence=None):
        """The lip-opening coordinate and its velocity for frames in X.

        Parameters
        ----------
        Fx : array [n, >= n_x]
        frame_sentence : array [n], optional (the training frames' by default)

        Returns
        -------
        shape : ndarray [n]
            Midline inner-lip gap relative to the mean frame, mm.
        velocity : ndarray [n]
            Its first difference within sentences, mm per frame.

        Notes
        -----
        The paper's S and V order frames by the first X component, which on
        its data is jaw opening. Rather than assume that, the opening is
        measured on the model: the vertical gap between the upper and lower
        inner-lip vertices near the midline, a linear function of ``Fx``.
        """
        fs = self.frame_sentence_ if frame_sentence is None else frame_sentence
        u = np.asarray(Fx, np.float64)[:, : self.n_x_] @ self.opening_weights_
        v = sentence_velocities(u[:, None], fs)[:, 0].astype(np.float64)
        return u, v

    def fit_transform(self, sequences, y=None):
        return self.fit(sequences).Y_

    # -- projection of new frames ---------------------------------------------------------
    def _check_frames(self, frames, what="frames"):
        F = np.asarray(frames, dtype=np.float32)
        if F.ndim == 2:
            F = F[None]
        if F.ndim != 3 or F.shape[1:] != (self.n_vertices_, 3):
            raise LipcapError(f"{what}: expected [n, {self.n_vertices_}, 3] vertices (the model's topology), got shape {F.shape}")
        bad = ~np.isfinite(F).reshape(F.shape[0], -1).all(1)
        if bad.any():
            raise LipcapError(f"{what}: frame {int(np.flatnonzero(bad)[0])} has NaN or infinite vertex coordinates")
        return F

    def stabilise(self, frames):
        """Rigidly align frames [n, V, 3] to the model's ``upper_face`` reference.

        Returns
        -------
        ndarray [n, V, 3] float32 (millimetres, the model's face frame)
        """
        F = self._check_frames(frames)
        R, t = kabsch(F[:, self.groups_["upper_face"]], self.reference_)
        return apply_rigid(F, R, t)

    def to_x(self, frames, *, stabilise: bool = True):
        """Coordinates of frames [n, V, 3] on the X basis (``Fx``), float64 [n, k]."""
        F = self._check_frames(frames)
        if stabilise:
            R, t = kabsch(F[:, self.groups_["upper_face"]], self.reference_)
        else:
            R, t = np.broadcast_to(np.eye(3), (F.shape[0], 3, 3)), np.zeros((F.shape[0], 3))
        flat = apply_rigid(F, R, t, mean=self.mean_.astype(np.float32).astype(np.float64))
        return flat.astype(np.float64) @ self.components_.T

    def from_x(self, Fx):
        """Frames [n, V, 3] float32 reconstructed from X coordinates [n, k'] (k' <= k)."""
        Fx = np.atleast_2d(np.asarray(Fx, np.float64))
        k = Fx.shape[1]
        return (self.mean_ + Fx @ self.components_[:k]).reshape(-1, self.n_vertices_, 3).astype(np.float32)

    def g_matrix(self, Fx, frame_sentence):
        """Rows of G for frames given by X coordinates, velocities within ``frame_sentence``."""
        Fx = np.asarray(Fx, np.float64)
        Fv = sentence_velocities(Fx[:, : self.n_x_], frame_sentence)
        return self._scaling.transform(Fx, Fv)

    def transform_sequence(self, seq_or_frames, sentence_slices=None):
        """Task-space coordinates Y [n, n_y] of new frames (out-of-sample projection).

        Parameters
        ----------
        seq_or_frames : MeshSequence, path or array [n, V, 3]
        sentence_slices : list of slice, optional
            Sentences of an array of frames (velocities never cross them);
            the whole array is one sentence by default. A sequence uses its own.
        """
        if isinstance(seq_or_frames, (str, Path)) or hasattr(seq_or_frames, "vertices"):
            seq = _open(seq_or_frames)
            if seq.n_vertices != self.n_vertices_ or not np.array_equal(seq.faces, self.faces_):
                raise LipcapError(f"{seq.path}: topology differs from the model's ({seq.n_vertices} vertices, {self.n_vertices_} expected)")
            fs = np.asarray(seq.frame_sentence)
            parts = []
            for a, b in seq.chunks(self.options.chunk_size):
                bad = ~np.isfinite(b).reshape(b.shape[0], -1).all(1)
                if bad.any():
                    raise LipcapError(f"{seq.path / 'vertices.npy'}: frame {a + int(np.flatnonzero(bad)[0])} has NaN or infinite vertex coordinates")
                parts.append(self.to_x(b))
            Fx = np.concatenate(parts) if parts else np.zeros((0, self.components_.shape[0]))
        else:
            F = self._check_frames(seq_or_frames)
            n = F.shape[0]
            fs = np.full(n, -1, np.int64)
            for k, sl in enumerate(sentence_slices or [slice(0, n)]):
                fs[sl] = k
            if (fs < 0).any():
                raise LipcapError(f"sentence slices leave frame {int(np.flatnonzero(fs < 0)[0])} of {n} uncovered")
            step = self.options.chunk_size
            Fx = np.concatenate([self.to_x(F[a : a + step]) for a in range(0, n, step)])
        return self._ts.transform(self.g_matrix(Fx, fs))

    def predict_states(self, Y):
        """The nearest K-means state of task-space points Y [n, >= state_dims] (int32 [n])."""
        Y = np.atleast_2d(np.asarray(Y, np.float64))[:, : self.state_dims]
        return cKDTree(self.centers_).query(Y)[1].astype(np.int32)

    assign_states = predict_states

    def markov_shape(self, n_frames: int):
        """``(K, d)``: the number of Markov states and their Y dimensions for ``n_frames`` training frames."""
        return self.options.markov_shape(n_frames)

    def predict_markov_states(self, Y):
        """The nearest Markov state (``markov_centers_``) of task-space points Y [n, >= markov_state_dims]."""
        C = self.markov_centers_
        Y = np.atleast_2d(np.asarray(Y, np.float64))[:, : C.shape[1]]
        return cKDTree(C).query(Y)[1].astype(np.int32)

    def predict_phases(self, Y, frame_sentence=None):
        """Four-way phase of new task-space trajectories Y [n, >= tangent_dims].

        The tangent vectors are those of the nearest training frame.
        """
        Y = np.atleast_2d(np.asarray(Y, np.float64))[:, : self.tangent_dims]
        fs = np.zeros(Y.shape[0], np.int64) if frame_sentence is None else np.asarray(frame_sentence)
        nn = cKDTree(self.Y_[:, : self.tangent_dims]).query(Y)[1]
        return classify_phases(Y, fs, self.s_[nn], self.v_[nn])

    def transform(self, X):
        """Task-space coordinates of new frames (a sequence, or one sentence of frames [n, V, 3])."""
        return self.transform_sequence(X)

    # -- access to the training frames ----------------------------------------------------
    def frames(self, indices):
        """Stabilised training frames F [len(indices), V, 3] float32, rebuilt from their X coordinates.

        ``mean_ + Fx_ @ components_``: the model holds no copy of the
        training frames, so these differ from them by what the ``k`` X
        components do not recover (see ``docs/manifold.md``).
        """
        idx = np.atleast_1d(np.asarray(indices, np.int64))
        n = self.Y_.shape[0]
        if idx.size and (idx.min() < -n or idx.max() >= n):
            raise ValueError(f"indices: frame index out of range, the model has {n} training frames")
        return self.from_x(self.Fx_[idx])

    # -- derived quantities ---------------------------------------------------------------------
    def geodesics(self, sources=None, *, direction: str = "future"):
        """Directed geodesic distances (minimum numbers of transitions) between states."""
        return geodesic_distances(self.adjacency_, sources=sources, direction=direction)

    @property
    def n_frames_(self) -> int:
        return int(self.Y_.shape[0])

    # -- persistence ----------------------------------------------------------------------
    def save(self, path, *, overwrite: bool = False) -> Path:
        """Save as a folder of ``.npy`` arrays and ``model.json`` (atomically).

        ``path`` is replaced only where lipcap's manifest proves it an earlier
        model (:func:`lipcap.atomic.replace_dir`); ``overwrite`` accepts any
        folder and still replaces only lipcap's own files there.
        """
        path = Path(path)
        ts = self._ts
        self.ts_reference_ = ts.reference_
        self.ts_centre_ = ts.centre_
        self.ts_basis_ = ts.basis_
        self.ts_landmarks_ = ts.landmark_index_ if ts.landmark_index_ is not None else np.zeros(0, np.int64)
        with atomic_dir(path, artefact=ARTEFACT, overwrite=overwrite) as tmp:
            for name in _ARRAYS:
                save_npy(tmp / f"{name.rstrip('_')}.npy", getattr(self, name))
            meta = {
                "format": FORMAT,
                "version": VERSION,
                "options": self.options.to_dict(),
                "n_vertices": self.n_vertices_,
                "n_frames": self.n_frames_,
                "fps": self.fps_,
                "n_x": self.n_x_,
                "alpha": self.alpha_,
                "beta": self.beta_,
                "total_variance": self.total_variance_,
                "pca_iterations": self.pca_iterations_,
                "pca_converged": self.pca_converged_,
                "task_space": {"method": ts.method, "power": ts.power_, "total_variance": ts.total_variance_,
                               "n_iter": ts.n_iter_, "landmarks": None if ts.landmark_index_ is None else int(ts.landmark_index_.size),
                               "route": "exact" if ts.landmark_index_ is None else "landmarks"},
                "kmeans": self.kmeans_method_,
                "sentence_ids": self.sentence_ids_,
                "sources": self.sources_,
                "groups": {k: v.tolist() for k, v in self.groups_.items()},
                "phone_labels": self.phone_labels_,
                "training_phone_labels": self.training_phone_labels_,
                "S": self.S_, "V": self.V_,
                "zero_velocity_plane": self.zero_velocity_plane_,
                "direction_r2": self.direction_r2_,
                "timings_seconds": self.timings_,
                "files": {
                    "Y.npy": "float32 [N, n_y] task-space coordinates of the training frames",
                    "labels.npy": "int32 [N] K-means state of each training frame",
                    "markov_labels.npy": "int32 [N] Markov state of each training frame (synthesis)",
                    "markov_centers.npy": "float64 [K, d] Markov state centres in the first d dimensions of Y",
                    "frame_sentence.npy": "int32 [N] index into sentence_ids",
                    "training_phone_sentence.npy": "int32 [Q] training sentence (index into sentence_ids) of each "
                                                   "stored phone label (training_phone_labels)",
                    "training_phone_times.npy": "float64 [Q, 2] start and end of each stored phone label, seconds "
                                                "from its sentence's first frame",
                    "sources": "provenance: the training sequences the model was built from (never read back)",
                },
            }
            save_json(tmp / "model.json", meta)
        return path

    @classmethod
    def load(cls, path) -> "ManifoldModel":
        """Load a model saved by :meth:`save`.

        Every entry of ``model.json`` and every array is checked against the
        tables of :mod:`manifold.schema` (types, dtypes, shapes, finite
        values, index ranges) before anything is used.

        Raises
        ------
        LipcapError
            One line naming the file and what is wrong with it.
        """
        path = Path(path)
        if not path.is_dir():
            raise LipcapError(f"{path}: no manifold model here (not a folder)")
        meta = read_model_json(path)
        m = cls(model_options(meta, path / "model.json"))
        arrays = check_model_folder(path, meta, m)
        for name in _ARRAYS:
            setattr(m, name, arrays[name.rstrip("_")])
        m.n_vertices_ = meta["n_vertices"]
        m.fps_ = float(meta.get("fps", 60.0))
        m.n_x_ = meta["n_x"]
        m.alpha_, m.beta_ = float(meta["alpha"]), float(meta["beta"])
        m.total_variance_ = float(meta["total_variance"])
        m.pca_iterations_ = int(meta.get("pca_iterations", 0))
        m.pca_converged_ = bool(meta.get("pca_converged", True))
        m.sentence_ids_ = list(meta["sentence_ids"])
        m.path_ = path
        m.sources_ = [dict(r) for r in meta["sources"]]  # provenance only
        m.groups_ = {k: np.asarray(v, np.int64) for k, v in meta["groups"].items()}
        m.phone_labels_ = list(meta["phone_labels"])
        m.training_phone_labels_ = list(meta["training_phone_labels"])
        m.S_, m.V_ = np.asarray(meta["S"], np.float64), np.asarray(meta["V"], np.float64)
        zp = meta["zero_velocity_plane"]
        m.zero_velocity_plane_ = {"normal": np.asarray(zp["normal"], np.float64), "offset": float(zp["offset"])}
        m.direction_r2_ = meta.get("direction_r2", {})
        m.timings_ = meta.get("timings_seconds", {})
        m.kmeans_method_ = meta.get("kmeans", "full")
        m.explained_variance_ = np.asarray(m.explained_variance_)
        m.recovered_variance_ratio_ = m.explained_variance_ / max(m.explained_variance_.sum(), 1e-300)
        m.y_recovered_ratio_ = m.y_eigenvalues_ / max(m.y_eigenvalues_.sum(), 1e-300)
        m._scaling = GScaling(m.n_x_)
        m._scaling.mu_, m._scaling.mu_vel_ = m.mu_, m.mu_vel_
        m._scaling.alpha_, m._scaling.beta_ = m.alpha_, m.beta_
        tsm = meta["task_space"]
        ts = TaskSpace(m.n_y, method=tsm["method"], landmarks=tsm.get("landmarks"))
        ts.reference_, ts.centre_, ts.basis_ = m.ts_reference_, m.ts_centre_, m.ts_basis_
        ts.power_ = int(tsm["power"])
        ts.total_variance_ = float(tsm["total_variance"])
        ts.n_iter_ = int(tsm.get("n_iter", 0))
        ts.landmark_index_ = m.ts_landmarks_ if m.ts_landmarks_.size else None
        ts.eigenvalues_ = m.y_eigenvalues_
        ts.explained_variance_ratio_ = m.y_variance_ratio_
        ts.Y_ = m.Y_
        m._ts = ts
        m._set_phone_stats()
        return m


def _check_scratch(folder) -> None:
    """A ``scratch_dir`` that cannot hold the build's scratch files is a one-line error (nothing is left in it)."""
    import tempfile

    if folder is None:
        return
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
        Path(tempfile.mkdtemp(prefix="lipcap-check-", dir=folder)).rmdir()
    except OSError as e:
        raise LipcapError(f"option scratch_dir = {folder}: cannot hold scratch files there "
                          f"({e.strerror or type(e).__name__})") from None
