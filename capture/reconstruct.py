"""The take-level reconstruction stage: every frame of a take to one fused surface.

For each frame, each stereo pair of the take's rig (``TAKE/rig.yaml``, or
the ``rig`` given) is rectified, matched (:func:`match_rectified`:
:func:`capture.match.match_stereo`, method ``zncc-sgm``, or OpenCV SGBM,
``sgbm``) and triangulated; with ``zncc-sgm`` the matches that a pod's colour
camera sees in the mouth's opening are dropped (:mod:`capture.mouth`); the
pods are fused into one mesh (:mod:`capture.fuse`). Every setting is in one
:class:`capture.options.ReconstructOptions`, recorded in each frame's
``.json`` and in ``quality.json``.

Outputs in the take folder::

    surfaces/<frame>.ply    fused mesh, rig frame, mm (binary PLY, vertex normals)
    surfaces/<frame>.json   that frame's figures and its files' record (written before they are renamed in)
    surfaces/quality.json   all frames' figures and the failures of the last run
    depth/<camera>/<frame>.npy       (``save_depth``) float32 z in the reference
    confidence/<camera>/<frame>.npy  camera's frame, mm, on its distorted grid; NaN / 0 where none

(names from :class:`lipcap.take.Take`).

Every file is written under a temporary name and renamed when complete, so
an interrupted run leaves finished frames only. Each frame's ``.json``
records the key of its inputs and settings (:func:`frame_key`); a rerun
reuses the frames whose key still holds and redoes the others.

A frame's ``.json`` is also the proof that lipcap wrote its mesh and depth
maps: it records each one's size and modification time, and is written
before they are renamed into place (a rename keeps the time), so a mesh
without a ``.json`` that records it is never lipcap's. Before any work a run
refuses to replace a file it cannot prove it wrote, and a ``quality.json``
without lipcap's ``format``: lipcap replaces only its own files.
Frames are grouped into segments of ``temporal_segment`` frames
(:func:`reconstruct_segment`, a pure module-level function of paths and
options, one task each, run through :func:`lipcap.parallel.run_tasks`):
within a segment each frame is matched from the previous frame's disparities
(``surfaces/.prior/<camera>/<frame>.npy``; the first frame of a segment and
any frame after a gap are searched fully), and a frame's key holds its prior
frame's (``previous``). See docs/reconstruction.md "Temporal prior".
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np

from capture.options import DisparityOptions, ReconstructOptions
from lipcap.atomic import atomic_path, load_json, save_json, save_npy
from lipcap.benchutil import step
from lipcap.errors import LipcapError
from lipcap.frames import camera_sources, frame_file_key, list_frames as camera_frames, missing_frame, read_frame
from lipcap.resume import ResumeTally, content_key, digest, file_key, parse_frames, stale_reason
from lipcap.take import Take

__all__ = ["frame_key", "reconstruct_frame", "reconstruct_segment", "reconstruct_take", "list_frames", "take_frames", "read_image",
           "read_colour_image", "pair_setup",
           "match_pair", "match_rectified", "depth_errors", "surface_errors", "pixel_surface_distances",
           "near_depth_steps", "mesh_scene", "seen_by_both"]

_SETUP_CACHE: dict = {}
_RIG_CACHE: dict = {}

#: The ``format`` of ``surfaces/quality.json``: how a rerun tells its own from a user's file of that name.
QUALITY_FORMAT = "lipcap-surfaces-quality"


def _read_integer_frame(path, size, rig_name):
    """:func:`lipcap.frames.read_frame`, refused (one line) if float or not of the rig's ``size``."""
    img = read_frame(path)
    if img.dtype == np.float32:  # no known scale for the speckle, nor for the colour
        raise LipcapError(f"{path}: float pixels; frames must be 8 or 16 bit integers")
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        raise LipcapError(f"{path}: image is {img.shape[1]}x{img.shape[0]} but {rig_name} gives {size[0]}x{size[1]} for this camera")
    return img


def read_image(path, *, size=None, rig_name: str = "rig.yaml"):
    """Read a frame as grey (8 or 16 bit, any format of :func:`lipcap.frames.read_frame`); one-line error if bad.

    16-bit images come back as float32 on the 8-bit scale (value / 257). An
    image whose size is not ``size`` is an error naming the rig file ``rig_name``.
    """
    import cv2

    img = _read_integer_frame(path, size, rig_name)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint16:
        img = img.astype(np.float32) / 257.0  # intensities on the 8-bit scale
    return img


def read_colour_image(path, *, size=None, rig_name: str = "rig.yaml"):
    """Read a colour camera's frame as BGR (8 or 16 bit); None for a grey image; one-line error if bad."""
    img = _read_integer_frame(path, size, rig_name)
    return img if img.ndim == 3 else None


def _read_rig(path):
    """:func:`lipcap.rigfile.read_rig`, cached per process by the file's path, size and modification time.

    Parsing the YAML of a two-pod rig took a third of a second, a tenth of a
    frame's work; a worker reads the same rig for every frame. The rig
    returned is shared: callers do not change it.
    """
    from lipcap.rigfile import read_rig

    path = Path(path)
    try:
        st = path.stat()
    except OSError:
        return read_rig(path)  # its own one-line error
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _RIG_CACHE:
        if len(_RIG_CACHE) > 8:
            _RIG_CACHE.clear()
        _RIG_CACHE[key] = read_rig(path)
    return _RIG_CACHE[key]


def _check_layout(take: Path, rig=None):
    t = Take(take)
    rig_path = t.rig_file(rig)
    rig = _read_rig(rig_path)
    if not rig.pairs:
        raise LipcapError(f"{rig_path}: no stereo pairs")
    images = t.images
    if not images.is_dir():
        raise LipcapError(f"{images}: no images folder")
    sources = camera_sources(images)
    needed = list(dict.fromkeys(c for pair in rig.pairs for c in pair))
    missing = [c for c in needed if c not in sources]
    if missing:
        raise LipcapError(f"{rig_path}: camera {missing[0]!r} has no folder or video in {images} "
                          f"(cameras there: {', '.join(sorted(sources)) or 'none'})")
    extra = sorted(set(sources) - set(rig.cameras))
    if extra:
        raise LipcapError(f"{rig_path}: {sources[extra[0]]} is a camera's images but {rig_path.name} has no camera {extra[0]!r}")
    return rig, needed


def take_frames(take, *, pattern=None, rig=None, colour: bool = False) -> dict[str, dict]:
    """Each paired camera's frames: camera -> {frame number: image file or video frame}.

    See :func:`lipcap.frames.list_frames` for the naming of frames and
    ``pattern``; ``rig`` is the rig file (default ``TAKE/rig.yaml``) whose
    pairs name the cameras. ``colour`` adds each pod's colour camera
    (:func:`capture.mouth.pod_colour_camera`) that has images in the take:
    the check of the mouth's opening reads them.
    """
    take = Path(take)
    rig_obj, needed = _check_layout(take, rig)
    if colour:
        there = camera_sources(Take(take).images)
        needed += [c for c in dict.fromkeys(_pod_colour(rig_obj).values()) if c is not None and c in there]
    return {cam: camera_frames(Take(take).camera_dir(cam), pattern=pattern) for cam in needed}


def _pod_colour(rig) -> dict:
    """Each pair (tuple) -> its pod's colour camera or None."""
    from capture.mouth import pod_colour_camera

    return {tuple(pair): pod_colour_camera(rig, pair) for pair in rig.pairs}


def _paired(rig) -> set:
    """The cameras of the rig's pairs."""
    return {c for pair in rig.pairs for c in pair}


def frame_sources(take, sources: dict, frame: int) -> dict:
    """Camera -> the image file or video frame of ``frame``; a camera without it gets the name it would have."""
    return {c: fr[frame] if frame in fr else missing_frame(Take(take).camera_dir(c), fr, frame) for c, fr in sources.items()}


def list_frames(take, *, pattern=None, rig=None) -> list[int]:
    """Frame numbers present for any camera of any pair (sorted)."""
    return sorted({f for fr in take_frames(take, pattern=pattern, rig=rig).values() for f in fr})


def pair_setup(rig_path, pair, *, volume_mm=None):
    """Rectification and disparity range of one pair (cached per process)."""
    from capture.rectify import DEFAULT_VOLUME_MM, disparity_range, stereo_rectify, working_volume
    from lipcap.rigfile import read_rig

    rig_path = Path(rig_path)
    vol = tuple(volume_mm or DEFAULT_VOLUME_MM)
    key = (str(rig_path.resolve()), rig_path.stat().st_mtime_ns, tuple(pair), vol)
    if key not in _SETUP_CACHE:
        rig = read_rig(rig_path)
        rect = stereo_rectify(rig[pair[0]], rig[pair[1]])
        d0, n = disparity_range(rect, working_volume(rig, size_mm=vol))
        if len(_SETUP_CACHE) > 8:
            _SETUP_CACHE.clear()
        _SETUP_CACHE[key] = (rect, d0, n)
    return _SETUP_CACHE[key]


def match_rectified(L, R, d0, n, *, options: DisparityOptions | None = None, mask=None, prior=None,
                    record: dict | None = None):
    """The matching step of ``lipcap reconstruct`` and ``lipcap disparity`` on a rectified pair.

    Parameters
    ----------
    L, R : array [H, W] (or [H, W, 3] for ``census-sgm``)
        Rectified reference and other image; ``census-sgm`` uses colour for
        its cost, segments and weighted median.
    d0, n : int
        Disparity range ``d0 ... d0 + n - 1``.
    options : capture.options.DisparityOptions, optional
        The method and its settings (default: those of ``lipcap reconstruct``).
    mask : bool [H, W], optional
        Pixels of ``L`` to match (the rectification's valid region).
    prior : float [H, W], optional
        ``zncc-sgm``: the same pair's disparity a frame before, bounding the
        search (:func:`capture.match.match_stereo`); ignored by ``sgbm``.
    record : dict, optional
        Receives ``temporal``, the matcher's record of the prior's use.

    Returns
    -------
    disparity : float32 [H, W]
        NaN where no match.
    confidence : float32 [H, W]
    rejected : dict
        Pixels removed by each check (``zncc-sgm``; empty for ``sgbm`` and
        ``census-sgm``).
    """
    from capture.match import match_stereo
    from capture.photo import match_photograph
    from capture.sgbm import sgbm_disparity

    o = DisparityOptions() if options is None else options
    if not isinstance(o, DisparityOptions):
        raise TypeError(f"options must be a capture.options.DisparityOptions, got {type(o).__name__}")
    if o.method == "zncc-sgm":
        res = match_stereo(L, R, min_disparity=d0, num_disparities=n, mask=mask, options=o.match, prior=prior)
        if record is not None:
            record["temporal"] = res.temporal
        return res.disparity, res.confidence, res.rejected
    if o.method == "census-sgm":
        res = match_photograph(L, R, min_disparity=d0, num_disparities=n, options=o.photo)
        disp, conf = res.disparity, res.confidence
        if mask is not None:
            outside = ~np.asarray(mask, bool)
            disp[outside], conf[outside] = np.nan, 0.0
        return disp, conf, {}
    if record is not None:
        record["temporal"] = {"prior": False}
    disp = sgbm_disparity(L, R, min_disparity=d0, num_disparities=n, block_size=o.sgbm.block_size)
    if mask is not None:
        disp[~np.asarray(mask, bool)] = np.nan
    return disp, np.isfinite(disp).astype(np.float32), {}


def match_pair(left_image, right_image, rect, d0, n, *, options: ReconstructOptions | None = None, prior=None,
               mouth=None):
    """Rectify and match one pair; returns (disparity, confidence, figures, view_cos).

    ``prior`` is the pair's rectified disparity of the frame before (the
    ``disparity`` this returned for it), or None for the full search;
    ``figures["temporal"]`` records its use.

    ``mouth`` is ``(camera, view)``: the pod's colour camera and its
    :class:`capture.mouth.MouthView` of this frame (None where no lips were
    found). With ``options.checks_opening()`` the matches whose point that
    camera sees in the mouth's opening at about the lips' depth are dropped
    (reason ``opening``, :func:`capture.mouth.disparity_outliers`);
    ``figures["opening"]`` records the check (None: not run).

    ``view_cos`` [H, W] is ``|cos|`` of the viewing angle of each matched
    surface point (:func:`capture.triangulate.view_cosine`), NaN where unknown.

    The matching is :func:`match_rectified` with ``options.matching()``
    (the defaults of :class:`capture.options.MatchOptions` are the measured
    production settings: docs/reconstruction.md). Then pixels whose surface
    is seen more obliquely than ``options.grazing_limit_deg`` from the line
    of sight are dropped: there a sub-pixel disparity error becomes a depth
    error growing as ``1 / cos``, and the other pod usually sees the same
    surface face on. Then (``zncc-sgm``) matches the upper or lower half of
    whose window correlates below ``options.half_window_zncc``
    (:func:`capture.match.row_outliers`) are dropped: the lips' opening
    bridged at the lips' depth where it is several rows high.
    """
    from capture.match import row_outliers
    from capture.triangulate import box_around, disparity_to_points, view_cosine

    o = ReconstructOptions() if options is None else options
    if not isinstance(o, ReconstructOptions):
        raise TypeError(f"options must be a capture.options.ReconstructOptions, got {type(o).__name__}")
    zncc_sgm = o.method == "zncc-sgm"
    with step("rectify"):
        L, R = rect.rectify(left_image, right_image)  # (reference, other) camera images
    record = {}
    disp, conf, rejected = match_rectified(L, R, d0, n, options=o.matching(), mask=rect.valid_left, prior=prior,
                                           record=record)
    with step("triangulation"):
        cosv = np.full(disp.shape, np.nan, np.float32)
        box = box_around(np.isfinite(disp), 4)
        if box is not None:  # only the box around the matched pixels
            y0, y1, x0, x1 = box
            P = disparity_to_points(disp, rect, box=(y0, y1, x0, x1))
            c = view_cosine(P, step=3)
            cosv[y0:y1, x0:x1] = np.where(np.isfinite(c), c, view_cosine(P, step=1))  # near holes and edges
            del P
    rows_bad = None
    if zncc_sgm and o.half_window_zncc is not None:
        # the lips' opening where it is several rows high: the upper or the lower half of the
        # window lies in it (judged on the map before the grazing filter, applied after it)
        with step("filters"):
            rows_bad = row_outliers(L, R, disp, row_zncc=None, half_zncc=o.half_window_zncc)
    if o.grazing_limit_deg is not None:
        with np.errstate(invalid="ignore"):
            grazing = np.isfinite(disp) & ~(cosv >= np.cos(np.deg2rad(o.grazing_limit_deg)))
        disp = np.where(grazing, np.nan, disp).astype(np.float32)
        conf = np.where(grazing, 0, conf).astype(np.float32)
        if zncc_sgm:
            rejected["grazing"] = int(grazing.sum())
    if rows_bad is not None:
        rows_bad &= np.isfinite(disp)
        disp = np.where(rows_bad, np.nan, disp).astype(np.float32)
        conf = np.where(rows_bad, 0, conf).astype(np.float32)
        rejected["row"] = rejected.get("row", 0) + int(rows_bad.sum())
    opening = None
    if mouth is not None and o.checks_opening():
        with step("filters"):
            disp, conf, opening = _drop_opening(disp, conf, rect, mouth, o.opening_depth_mm)
        rejected["opening"] = opening["dropped"]
    lit = rect.valid_left & (L > 4.0)
    figures = {
        "min_disparity": int(d0), "num_disparities": int(n),
        "matched_pixels": int(np.isfinite(disp).sum()),
        "matched_fraction_of_lit": float(np.isfinite(disp)[lit].mean()) if lit.any() else 0.0,
        "median_confidence": float(np.median(conf[np.isfinite(disp)])) if np.isfinite(disp).any() else 0.0,
        "rejected": rejected,
        "temporal": record["temporal"],
        "opening": opening,
    }
    return disp, conf, figures, cosv


def _drop_opening(disp, conf, rect, mouth, depth_mm):
    """The opening check of :func:`match_pair`: (disparity, confidence, its figures)."""
    from capture.mouth import disparity_outliers

    camera, view = mouth
    fig = {"colour_camera": camera.name, "lips_found": view is not None, "dropped": 0}
    if view is None:
        return disp, conf, fig
    fig.update(lip_hue_threshold=view.threshold, lip_pixels=int(view.lips.sum()),
               opening_pixels=int(view.opening.sum()))
    bad = disparity_outliers(disp, rect, camera, view, depth_mm=depth_mm)
    fig["dropped"] = int(bad.sum())
    if fig["dropped"]:
        disp = np.where(bad, np.nan, disp).astype(np.float32)
        conf = np.where(bad, 0, conf).astype(np.float32)
    return disp, conf, fig


def reconstruct_frame(task: dict) -> dict:
    """Reconstruct one frame of a take (a picklable task; see the module notes).

    With ``prior_frame`` in the task, the matching starts from that frame's
    saved disparities (``surfaces/.prior/``); see :func:`reconstruct_segment`.

    Parameters
    ----------
    task : dict
        ``take`` (path), ``frame`` (int), ``options``
        (:meth:`capture.options.ReconstructOptions.to_dict`; default all
        defaults), ``save_depth`` (bool), ``out`` (surfaces folder name),
        ``rig`` (the rig file; default ``TAKE/rig.yaml``),
        ``key`` (recorded in the frame's ``.json``; see :func:`reconstruct_take`),
        ``prior_frame`` (the frame whose disparities bound the search; none:
        the full search).

    Returns
    -------
    dict
        The frame's quality figures (also written to ``surfaces/<frame>.json``).
    """
    return _reconstruct_frame(task, None)[0]


def reconstruct_segment(task: dict) -> list:
    """Reconstruct frames of one segment in order, each matched from the previous one's disparities.

    Parameters
    ----------
    task : dict
        ``frames``: the frames' tasks (:func:`reconstruct_frame`), in order.
        A frame whose ``prior_frame`` is the frame just computed takes its
        disparities from memory, any other from ``surfaces/.prior/``.

    Returns
    -------
    list of dict
        Per frame, ``frame`` and ``error`` (None, or the one-line message of
        its failure). The frame after a failed one is searched fully and
        recorded so (its key without the prior), so that a rerun redoes it.
    """
    out, last, priors = [], None, None
    threads = _within_budget(task.get("threads"))
    with task_threads(threads):
        for ft in task["frames"]:
            last, priors = _segment_frame(dict(ft, threads=threads), last, priors, out)
    return out


def _within_budget(threads: int | None) -> int | None:
    """A task's threads, at most the thread budget of the pool worker it runs in (lipcap.parallel.worker_threads)."""
    from lipcap.parallel import worker_threads

    budget = worker_threads()
    if budget is None:
        return threads
    return budget if threads is None else min(int(threads), budget)


@contextlib.contextmanager
def task_threads(threads: int | None):
    """Run a task's work on at most ``threads`` threads (None: as configured, all CPUs by default).

    A pool with one worker per CPU gives each task one thread: numba's parallel
    loops, OpenCV and the pairs of a frame then run serially in the worker, and
    the pool's tasks side by side keep the CPUs busy without the per-call cost
    and the serial parts of thread-level parallelism (docs/reconstruction.md,
    "Throughput"). The results do not change: no loop reduces across threads.
    """
    if threads is None:
        yield
        return
    import cv2
    import numba

    threads = max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS))
    before_nb, before_cv = numba.get_num_threads(), cv2.getNumThreads()
    numba.set_num_threads(threads)
    cv2.setNumThreads(threads)
    try:
        yield
    finally:
        numba.set_num_threads(before_nb)
        cv2.setNumThreads(before_cv)


def _segment_frame(ft: dict, last, priors, out: list):
    """One frame of :func:`reconstruct_segment`; returns (its frame, its disparities or None)."""
    if ft.get("prior_frame") is not None and ft["prior_frame"] == last and priors is None:
        ft["prior_frame"], ft["key"] = None, _without_prior(ft.get("key"))  # its prior failed
    try:
        _, priors = _reconstruct_frame(ft, priors if ft.get("prior_frame") == last else None)
        out.append({"frame": ft["frame"], "error": None})
    except Exception as e:  # noqa: BLE001 -- one failed frame does not lose the segment's others
        priors = None
        out.append({"frame": ft["frame"], "error": str(e) if isinstance(e, LipcapError) else f"{type(e).__name__}: {e}"})
    return ft["frame"], priors


def _without_prior(key):
    return None if key is None else dict(key, previous=None)


def _load_priors(t: Take, frame: int, cameras, folder) -> dict:
    """The saved disparities of ``frame`` (reference camera -> array)."""
    from lipcap.atomic import load_npy

    return {c: load_npy(t.prior(frame, c, folder)).astype(np.float32) for c in cameras}


def _pair_surface(left, right, rect, d0, n, opts, prior, save_depth, colour=None):
    """One pair of a frame: matched (:func:`match_pair`), its depth maps (or None) and its grid mesh.

    ``colour`` is ``(camera, image)``: the pod's colour camera and its frame (None: a grey one) for
    the opening check, or None.
    """
    from capture.fuse import pod_surface
    from capture.triangulate import depth_and_values_on_camera_grid

    tp = time.perf_counter()
    mouth = None
    if colour is not None:
        from capture.mouth import mouth_view

        with step("filters"):
            mouth = (colour[0], None if colour[1] is None else mouth_view(colour[1], lip_hue=opts.opening_lip_hue))
    disp, conf, fig, cosv = match_pair(left, right, rect, d0, n, options=opts, prior=prior, mouth=mouth)
    fig["seconds"] = time.perf_counter() - tp
    fig["reference_camera"] = rect.left.name
    depth = None
    if save_depth:
        with step("triangulation"):
            z, c = depth_and_values_on_camera_grid(disp, conf, rect)
        depth = (np.asarray(z, np.float32), np.where(np.isfinite(z), c, 0).astype(np.float32))
    with step("fusion"):
        surf = pod_surface(disp, rect, confidence=conf, view_cos=cosv, options=opts.fuse)
    return disp, fig, depth, surf


def _per_pair(fn, work: list, threads: int | None = None) -> list:
    """``fn(*args)`` for each pair's arguments, the pairs in concurrent threads (results in order).

    Much of a pair's work is NumPy and OpenCV outside numba's parallel loops,
    on one core: two pairs side by side keep both cores busy (same results:
    the pairs share nothing). Each thread records its steps itself
    (:func:`lipcap.benchutil.add_steps`), so a step's seconds are summed over
    the threads and may exceed the frame's.
    """
    from concurrent.futures import ThreadPoolExecutor

    from lipcap.benchutil import add_steps, record_steps

    if len(work) < 2 or threads == 1:  # one thread for the task (task_threads): the pairs one after the other
        return [fn(*a) for a in work]
    import numba

    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet in this process
        layer = None
    if layer not in ("omp", "tbb"):  # numba's workqueue layer aborts on concurrent launches
        return [fn(*a) for a in work]
    # numba's thread count is per thread: each pair's thread gets its share of the task's, not the default
    share = max(1, (numba.get_num_threads() if threads is None else int(threads)) // len(work))

    def run(args):
        steps = {}
        numba.set_num_threads(min(share, numba.config.NUMBA_NUM_THREADS))
        with record_steps(steps):
            return fn(*args), steps

    with ThreadPoolExecutor(len(work), thread_name_prefix="lipcap-pair") as pool:
        done = list(pool.map(run, work))
    for _, steps in done:
        add_steps(steps)
    return [r for r, _ in done]


def _reconstruct_frame(task: dict, priors: dict | None):
    """:func:`reconstruct_frame` given the prior frame's disparities (or None: load them if the task names
    a ``prior_frame``); returns (figures, this frame's disparities by reference camera)."""
    from capture.fuse import fuse_pods, write_ply

    t0, c0 = time.perf_counter(), time.process_time()
    opts = ReconstructOptions.from_dict(task.get("options") or {})
    take = Path(task["take"])
    frame = int(task["frame"])
    t = Take(take)
    out = t.surfaces(task.get("out", "surfaces"))
    rig_path = t.rig_file(task.get("rig"))
    rig = _read_rig(rig_path)
    sources = task.get("images") or frame_sources(take, take_frames(take, rig=rig_path, colour=opts.checks_opening()),
                                                  frame)
    colour = {p: c for p, c in _pod_colour(rig).items() if c in sources} if opts.checks_opening() else {}
    images, colour_images = {}, {}
    with step("read_images"):
        for pair in rig.pairs:  # read everything first: a bad file fails the frame before any work
            for cam in pair:
                images[cam] = read_image(sources[cam], size=rig[cam].size, rig_name=rig_path.name)
        for cam in dict.fromkeys(colour.values()):
            colour_images[cam] = read_colour_image(sources[cam], size=rig[cam].size, rig_name=rig_path.name)
    prior_frame = task.get("prior_frame")
    setups = [pair_setup(rig_path, pair, volume_mm=opts.volume_mm) for pair in rig.pairs]
    if prior_frame is not None and priors is None:
        with step("read_prior"):
            priors = _load_priors(t, int(prior_frame), [r[0].left.name for r in setups], out)
    surfaces, pairs_q, maps, disparities = [], {}, {}, {}
    work = [(images[rect.left.name], images[rect.right.name], rect, d0, n, opts,
             None if priors is None else priors[rect.left.name], bool(task.get("save_depth")),
             (rig[colour[tuple(pair)]], colour_images[colour[tuple(pair)]]) if tuple(pair) in colour else None)
            for pair, (rect, d0, n) in zip(rig.pairs, setups)]
    for pair, (disp, fig, depth, surf) in zip(rig.pairs, _per_pair(_pair_surface, work, task.get("threads"))):
        rect = surf.rect
        disparities[rect.left.name] = disp
        if depth is not None:
            maps[_rel(take, t.depth_map(task.get("depth_out", "depth"), rect.left.name, frame))] = depth[0]
            maps[_rel(take, t.depth_map(task.get("confidence_out", "confidence"), rect.left.name, frame))] = depth[1]
        surfaces.append(surf)
        pairs_q[f"{pair[0]}+{pair[1]}"] = fig
    tf = time.perf_counter()
    with step("fusion"):
        mesh, stats = fuse_pods(surfaces, options=opts.fuse)
    if len(mesh.triangles) == 0:
        raise LipcapError(f"frame {frame}: no surface reconstructed (images dark or outside the working volume?)")
    ply_rel = _rel(take, t.surface(frame, out))
    # the files this frame replaces that the earlier .json proves lipcap's (checked before the run):
    # still proven by the new .json should the run stop between writing it and the renames
    before = _recorded_outputs(t.surface_record(frame, out))
    with step("write_outputs"), contextlib.ExitStack() as renames:
        outputs = {}
        for rel, a in maps.items():
            tmp = renames.enter_context(atomic_path(take / rel))
            with open(tmp, "wb") as fh:
                np.save(fh, a, allow_pickle=False)
            outputs[rel] = [file_key(tmp)]
        tmp = renames.enter_context(atomic_path(take / ply_rel))
        write_ply(tmp, mesh, atomic=False)
        outputs[ply_rel] = [file_key(tmp)]  # the rename below keeps size and modification time
        if opts.uses_prior():
            for cam, disp in disparities.items():  # the next frame's prior (float16: 1/32 px at 100 px)
                save_npy(t.prior(frame, cam, out), disp.astype(np.float16))
        for rel, keys in outputs.items():
            old = file_key(take / rel)
            if old is not None and old in before.get(rel, []):
                keys.append(old)
        q = {
            "frame": frame, "method": opts.method, "options": opts.to_dict(), "pairs": pairs_q, "fusion": stats,
            "fusion_seconds": time.perf_counter() - tf, "seconds": time.perf_counter() - t0,
            # the process's CPU time over the frame, all its threads (one task at a time per process)
            "cpu_seconds": time.process_time() - c0,
            "ply_size": outputs[ply_rel][0][0], "outputs": outputs, "rig": str(rig_path),
            "prior_frame": None if prior_frame is None else int(prior_frame),
        }
        if task.get("key") is not None:
            # what made this frame (see reconstruct_take), and its outputs, so that a rerun can tell
            # a finished frame from a stale or damaged one
            q["key"] = task["key"]
            q["depth"] = [task.get("depth_out", "depth"), task.get("confidence_out", "confidence")] if task.get("save_depth") else None
            q["reference_cameras"] = [p["reference_camera"] for p in pairs_q.values()]
        save_json(t.surface_record(frame, out), q)  # first the proof, then (leaving the stack) the files it proves
    return q, disparities


def _rel(take: Path, path: Path) -> str:
    """How an output is named in a frame's record: relative to the take (absolute when outside it)."""
    try:
        return path.relative_to(take).as_posix()
    except ValueError:
        return path.as_posix()


def _recorded_outputs(js: Path) -> dict:
    """The files a frame's ``.json`` records as lipcap's: path relative to the take -> list of ``[size, mtime_ns]``.

    The first key of each is the file as that frame finished it; any other is
    the file it replaced. A ``.json`` that is missing, unreadable or of
    another shape records nothing.
    """
    try:
        q = load_json(js)
    except (LipcapError, OSError):
        return {}
    outputs = q.get("outputs") if isinstance(q, dict) else None
    if not isinstance(outputs, dict):
        return {}
    good = lambda k: (isinstance(k, list) and len(k) == 2  # noqa: E731
                      and all(isinstance(v, int) and not isinstance(v, bool) for v in k))
    return {rel: [k for k in keys if good(k)] for rel, keys in outputs.items()
            if isinstance(rel, str) and isinstance(keys, list)}


def _proven(take: Path, rel: str, recorded: dict) -> bool:
    """Whether the file ``take/rel`` is absent or one that a frame's ``.json`` proves lipcap wrote."""
    p = take / rel
    if not (p.exists() or p.is_symlink()):
        return True
    return not p.is_symlink() and p.is_file() and file_key(p) in recorded.get(rel, [])


def _is_own_quality(path: Path) -> bool:
    try:
        q = load_json(path)
    except (LipcapError, OSError):
        return False
    return isinstance(q, dict) and q.get("format") == QUALITY_FORMAT


def _refuse_unproven(take: Path, outdir: Path, frames: list[int], rig, *, volume_mm, depth: list | None,
                     rig_path=None) -> None:
    """Refuse, before any work, to replace a file of these frames, or ``quality.json``, that lipcap did not write.

    Raises
    ------
    LipcapError
        One line naming the file and saying to move it away.
    """
    t = Take(take)
    q = t.quality(outdir)
    if (q.exists() or q.is_symlink()) and not _is_own_quality(q):
        raise LipcapError(f"{q}: not a quality record lipcap wrote (no \"format\": \"{QUALITY_FORMAT}\"); "
                          f"refusing to replace it: move it away and rerun")
    cams = []
    if depth is not None:  # the cameras whose grids carry the depth maps (the left of each rectified pair)
        rp = t.rig_file(rig_path)
        cams = [pair_setup(rp, pair, volume_mm=volume_mm)[0].left.name for pair in rig.pairs]
    for f in frames:
        record = t.surface_record(f, outdir)
        recorded = _recorded_outputs(record)
        rels = [_rel(take, t.surface(f, outdir))]
        rels += [_rel(take, t.depth_map(d, c, f)) for d in (depth or []) for c in cams]
        for rel in rels:
            if not _proven(take, rel, recorded):
                raise LipcapError(f"{take / rel}: frame {f}'s output is there but no {record.name} of lipcap's records "
                                  f"it (not written by lipcap, or changed since); refusing to replace it: move it away "
                                  f"and rerun")


def frame_key(take: Path, rig, frame: int, settings: dict, *, sources=None, rig_path=None) -> dict:
    """The key of one frame's reconstruction: its images, the rig used and the settings.

    Images are keyed by size and modification time (reading them all to hash
    would cost more than a frame's matching at small sizes); the rig file by
    its content, so touching it without a change, or passing a copy of it
    with ``--rig``, keeps the frames, and another rig redoes them.

    Parameters
    ----------
    take : Path
    rig : Rig
        The take's rig (its pairs name the cameras whose images count).
    frame : int
    settings : dict
        Every option of the run (:meth:`capture.options.ReconstructOptions.to_dict`):
        changing any one redoes the frame.
    sources : dict, optional
        Camera -> frame number -> image file or video frame
        (:func:`take_frames`, with ``colour`` as the settings' opening check;
        listed so from the take when not given). Every camera in it counts.
    rig_path : path-like, optional
        The rig file used (default ``TAKE/rig.yaml``).

    Returns
    -------
    dict
        ``inputs`` (``images``: camera -> ``[size, mtime_ns]``, ``rig``: content
        hash) and ``settings``.
    """
    rig_path = Take(take).rig_file(rig_path)
    if sources is None:  # the pods' colour cameras among them while the opening check reads them
        sources = take_frames(take, rig=rig_path, colour=ReconstructOptions.from_dict(settings).checks_opening())
    cams = sorted(_paired(rig) | set(sources))
    images = {c: frame_file_key(sources[c][frame]) if frame in sources.get(c, {}) else None for c in cams}
    return {"inputs": {"images": images, "rig": content_key(rig_path)}, "settings": settings}


def _prior_source(frame: int, chosen: set, options: ReconstructOptions):
    """The frame whose disparities bound ``frame``'s search: the one before, when it is also being
    reconstructed and in the same segment (``temporal_segment`` frames from frame 0); else None."""
    n = options.temporal_segment
    prev = frame - 1
    return prev if prev in chosen and prev // n == frame // n else None


def _segments(tasks: list, options: ReconstructOptions) -> list:
    """The frames' tasks grouped into segments (same ``frame // temporal_segment``), each in order."""
    groups: dict = {}
    for t in sorted(tasks, key=lambda t: t["frame"]):
        groups.setdefault(t["frame"] // options.temporal_segment, []).append(t)
    return list(groups.values())


def _threads_per_task(executor, jobs, tasks: int):
    """Threads for each segment task: the CPUs shared among the local pool's busy workers (None: an
    executor of unknown size, such as Dask's, whose workers keep their own settings)."""
    from lipcap.executor import current_default, in_worker
    from lipcap.parallel import default_jobs

    if in_worker():  # nested: inline in a worker that already has its share
        return None
    if executor is not None:
        workers = getattr(executor, "_max_workers", None)
    elif jobs not in (None, 0):
        workers = int(jobs)
    else:
        default = current_default()
        if default is not None and (default[1] is not None or default[0].kind != "local"):
            return None
        workers = default[0].workers if default is not None else None
        workers = workers or default_jobs()
    if not workers:
        return None
    return max(1, default_jobs() // max(1, min(int(workers), tasks)))


def _outcomes(results) -> tuple[list, list]:
    """The frames done and the failures (``{"frame", "error"}``) of the segments' results."""
    failures, done = [], []
    for seg, res, e in results:
        for i, ft in enumerate(seg["frames"]):
            err = (str(e) if isinstance(e, LipcapError) else f"{type(e).__name__}: {e}") if e is not None \
                else res[i]["error"]
            if err is None:
                done.append(ft["frame"])
            else:
                failures.append({"frame": ft["frame"], "error": err})
    return done, failures


def _frame_state(outdir: Path, take: Path, frame: int, key: dict, depth: list | None, prior_cams=()):
    """Why frame ``frame`` must be (re)done, or ``None`` if its finished files can be reused
    (with ``prior_cams``, its saved disparities must be there for the next frame)."""
    t = Take(take)
    ply, js = t.surface(frame, outdir), t.surface_record(frame, outdir)
    if not (ply.is_file() and js.is_file()):
        return "new"
    try:
        q = load_json(js)
    except LipcapError:
        return "missing"
    rec = q.get("key") if isinstance(q, dict) else None
    why = stale_reason(rec, key)
    if why is not None:
        return why
    recorded = _recorded_outputs(js)
    if not all(t.prior(frame, c, outdir).is_file() for c in prior_cams):
        return "missing"
    if recorded.get(_rel(take, ply), [None])[:1] != [file_key(ply)]:
        return "missing"  # the mesh was replaced or cut short after it was finished (or the run stopped before its rename)
    if depth is not None:
        # depth maps were asked for: a frame finished without them, or with them elsewhere, is redone
        if q.get("depth") != depth:
            return "settings"
        cams = q.get("reference_cameras")
        if not isinstance(cams, list) or not cams or not all(isinstance(c, str) for c in cams):
            return "missing"
        if not all(recorded.get(_rel(take, t.depth_map(d, c, frame)), [None])[:1] == [file_key(t.depth_map(d, c, frame))]
                   for d in depth for c in cams):
            return "missing"
    return None


def reconstruct_take(take, *, options: ReconstructOptions | None = None, frames=None, jobs=None, executor=None,
                     progress: bool = True, save_depth: bool = False, redo: bool = False,
                     out: str = "surfaces", depth_out: str = "depth", confidence_out: str = "confidence",
                     pattern: str | None = None, rig=None) -> dict:
    """Reconstruct every frame of a take that is not finished with the same inputs and settings.

    A frame is reused when its ``surfaces/<frame>.json`` records the same key
    (:func:`frame_key`: the frame's images, the rig used and every option)
    and, with ``save_depth``, its depth maps
    are there; any other frame is redone and its files overwritten. Depth maps
    are an extra output: a frame finished with them also serves a run without.
    The take is locked for the run (:func:`lipcap.lock.stage_lock`).

    Parameters
    ----------
    take : path-like
    options : capture.options.ReconstructOptions, optional
        Every setting of the stage (default: the production settings);
        recorded in each frame's ``.json`` and in ``quality.json``.
    frames : str or list of int, optional
        ``"A:B"`` (frame numbers ``A <= f < B``) or explicit numbers.
    jobs : int, optional
        Worker processes (all CPUs by default).
    executor : concurrent.futures.Executor, optional
    save_depth : bool
        Also write depth and confidence maps on the reference cameras' grids
        (always full resolution, whatever ``options.fuse.stride``).
    redo : bool
        Recompute frames that are already finished.
    out, depth_out, confidence_out : str
        Output folders: names inside the take, or absolute paths.
    pattern : str, optional
        Frame image names (``cam_{frame:04d}.png``; see
        :func:`lipcap.frames.parse_pattern`) instead of the automatic naming.
    rig : path-like, optional
        The rig file to use (``lipcap calibrate -o``); default ``TAKE/rig.yaml``.
        Its cameras must be the take's camera folders, at the images' sizes;
        its content is part of each frame's key.

    Returns
    -------
    dict
        ``done`` (frames computed now), ``skipped`` (finished frames reused),
        ``reused`` (their number), ``redone`` (frames computed now by reason:
        ``new``, ``settings``, ``inputs``, ``previous`` (the prior frame's key
        changed), ``missing``, ``no_key``, ``redo``),
        ``failures`` (list of ``{"frame", "error"}``), ``quality_path``.
    """
    from lipcap.lock import stage_lock
    from lipcap.parallel import run_tasks
    from lipcap.rigfile import read_rig

    take = Path(take).resolve()  # the tasks' paths are absolute: workers may run in another directory
    if not take.is_dir():
        raise LipcapError(f"{take}: take folder not found")
    options = ReconstructOptions() if options is None else options
    if not isinstance(options, ReconstructOptions):
        raise TypeError(f"options must be a capture.options.ReconstructOptions, got {type(options).__name__}")
    ws = Take(take)
    with stage_lock(take, "reconstruct"):
        rig_path = ws.rig_file(rig)
        sources = take_frames(take, pattern=pattern, rig=rig_path, colour=options.checks_opening())
        rig = read_rig(rig_path)
        paired = _paired(rig)
        all_frames = sorted({f for c, fr in sources.items() if c in paired for f in fr})
        if not all_frames:
            how = f"named {pattern!r}" if pattern is not None else "(PNG, JPEG or TIFF images numbered in their names, or a video)"
            raise LipcapError(f"{ws.images}: no frames {how} found for cameras {', '.join(sources)}")
        if isinstance(frames, (list, tuple)):
            chosen = [int(f) for f in frames]
            absent = [f for f in chosen if f not in set(all_frames)]
            if absent:
                raise LipcapError(f"frame {absent[0]} is not in {ws.images} (frames {all_frames[0]}..{all_frames[-1]})")
        else:
            chosen = parse_frames(frames, all_frames, what=str(take))
        ws.check_rig_cameras(rig_path, rig, sources)
        outdir = ws.surfaces(out)
        settings = options.to_dict()
        depth = [depth_out, confidence_out] if save_depth else None
        tally = ResumeTally()
        tasks, skipped, keys = [], [], {}
        chained = options.uses_prior()
        prior_cams = [pair_setup(rig_path, pair, volume_mm=options.volume_mm)[0].left.name
                      for pair in rig.pairs] if chained else []
        chosen_set = set(chosen)
        for f in sorted(chosen_set):
            key = frame_key(take, rig, f, settings, sources=sources, rig_path=rig_path)
            prev = _prior_source(f, chosen_set, options) if chained else None
            key["previous"] = None if prev is None else {"frame": prev, "key": digest(keys[prev])}
            keys[f] = key
            why = "redo" if redo else _frame_state(outdir, take, f, key, depth, prior_cams)
            tally.add(why)
            if why is None:
                skipped.append(f)
                continue
            tasks.append({"take": str(take), "frame": f, "options": settings,
                          "save_depth": bool(save_depth), "out": out, "depth_out": depth_out,
                          "confidence_out": confidence_out, "key": key, "rig": str(rig_path.resolve()),
                          "images": frame_sources(take, sources, f), "prior_frame": prev})
        _refuse_unproven(take, outdir, [k["frame"] for k in tasks], rig, volume_mm=options.volume_mm, depth=depth,
                         rig_path=rig_path)
        segments = _segments(tasks, options)
        threads = _threads_per_task(executor, jobs, len(segments))
        results = run_tasks(reconstruct_segment, [{"frames": g, "threads": threads} for g in segments],
                            executor=executor, jobs=jobs,
                            desc="reconstruct", progress=progress)
        done, failures = _outcomes(results)
        quality = []
        for f in all_frames:
            p = ws.surface_record(f, outdir)
            if p.is_file():
                try:
                    quality.append(load_json(p))
                except LipcapError:
                    pass
        qpath = ws.quality(outdir)
        if quality or failures:
            save_json(qpath, {"format": QUALITY_FORMAT, "rig": str(rig_path), "options": settings, "frames": quality,
                              "failures": failures,
                              "resume": tally.as_dict()})
    return {"done": done, "skipped": skipped, **tally.as_dict(),
            "failures": failures, "quality_path": str(qpath)}


# -- evaluation against truth (benchmark and tests) ---------------------------------------------
def _pixel_points(cam, xs, ys, depth):
    """The rig-frame points [N, 3] of pixels ``(xs, ys)`` of ``cam``'s distorted grid at camera-frame ``depth`` (mm)."""
    n = cam.undistort(np.stack([xs, ys], -1).astype(np.float64).reshape(-1, 1, 2), iterations=40, eps=1e-10)
    Xc = np.concatenate([n, np.ones((len(n), 1))], 1) * np.asarray(depth, np.float64)[:, None]  # z = depth
    return (Xc - cam.t) @ cam.R  # x_cam = R x + t


def seen_by_both(depth_a, cam_a, depth_b, cam_b, *, tolerance_mm: float = 1.0):
    """Pixels of camera ``a`` whose surface point camera ``b`` also sees.

    Parameters
    ----------
    depth_a, depth_b : float [H, W]
        True camera-frame depth on each camera's distorted grid (NaN = none).
    cam_a, cam_b : Camera
    tolerance_mm : float, keyword-only
        Largest difference between the point's depth in ``b`` and ``b``'s
        depth map there (bilinear) for it to count as not occluded.

    Returns
    -------
    bool [H, W]
    """
    h, w = depth_a.shape
    ys, xs = np.nonzero(np.isfinite(depth_a))
    mask = np.zeros((h, w), bool)
    if not len(xs):
        return mask
    X = _pixel_points(cam_a, xs, ys, depth_a[ys, xs])
    zb = (X @ cam_b.R.T + cam_b.t)[:, 2]
    p = cam_b.project(X)
    hb, wb = depth_b.shape
    ok = (p[:, 0] >= 0) & (p[:, 0] <= wb - 1) & (p[:, 1] >= 0) & (p[:, 1] <= hb - 1) & (zb > 0)
    from scipy.ndimage import map_coordinates

    Zb = np.asarray(depth_b, np.float64)
    look = map_coordinates(Zb, [p[:, 1], p[:, 0]], order=1, mode="constant", cval=np.nan)
    near = map_coordinates(Zb, [p[:, 1], p[:, 0]], order=0, mode="constant", cval=np.nan)
    with np.errstate(invalid="ignore"):
        ok &= (np.abs(look - zb) < tolerance_mm) | (np.abs(near - zb) < tolerance_mm)
    mask[ys[ok], xs[ok]] = True
    return mask


def depth_errors(depth, truth, mask):
    """Depth error figures over ``mask`` (NaN estimates count as incomplete).

    Returns
    -------
    dict
        ``median_abs_depth_error_mm``, ``rms_depth_error_mm``, ``completeness``,
        ``pixels`` (size of the mask).
    """
    e = (np.asarray(depth, np.float64) - np.asarray(truth, np.float64))[mask]
    done = np.isfinite(e)
    e = e[done]
    return {
        "median_abs_depth_error_mm": float(np.median(np.abs(e))) if e.size else None,
        "rms_depth_error_mm": float(np.sqrt(np.mean(e**2))) if e.size else None,
        "completeness": float(done.mean()) if done.size else 0.0,
        "pixels": int(mask.sum()),
    }


def surface_errors(ply_path, vertices, faces):
    """Distances (mm) from a reconstructed mesh's vertices to the true surface.

    Returns
    -------
    dict
        ``surface_rms_mm``, ``surface_median_mm``, ``surface_p99_mm``, ``vertices``.
    """
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(ply_path))
    P = np.asarray(mesh.vertices, np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)), o3d.core.Tensor(np.asarray(faces, np.uint32)))
    d = scene.compute_distance(o3d.core.Tensor(P)).numpy().astype(np.float64) if len(P) else np.zeros(0)
    return {
        "surface_rms_mm": float(np.sqrt(np.mean(d**2))) if d.size else None,
        "surface_median_mm": float(np.median(d)) if d.size else None,
        "surface_p99_mm": float(np.percentile(d, 99)) if d.size else None,
        "vertices": int(len(P)),
    }


def pixel_surface_distances(depth, cam, vertices, faces, mask=None, *, scene=None):
    """Distance from each estimated pixel's point to a true mesh (mm).

    A depth error along the line of sight overstates how far a point lies
    from the surface where the point has slid off an occluding profile: a
    point a fraction of a millimetre beside the nose's edge, at the nose's
    depth, is many millimetres in front of the cheek its pixel sees.

    Parameters
    ----------
    depth : float [H, W]
        Estimated camera-frame depth on the camera's own (distorted) pixel
        grid, mm; NaN where there is none.
    cam : lipcap.rigfile.Camera
        The camera, in the frame of ``vertices``.
    vertices, faces : arrays [V, 3], [T, 3]
        The true mesh (mm).
    mask : bool [H, W], optional
        The pixels to judge (default: all); those without an estimate are
        passed over.
    scene : open3d.t.geometry.RaycastingScene, optional
        The mesh already in a scene (one per mesh, for several cameras);
        ``vertices`` and ``faces`` are then not read.

    Returns
    -------
    float64 [N]
        Over the judged pixels with an estimate, in row-major order: from the
        pixel's point to the nearest point of the mesh (Open3D
        ``RaycastingScene.compute_distance``). This judges the points' shape,
        not each pixel: a point that took a nearer surface's depth lies close
        to that surface and scores near 0.
    """
    import open3d as o3d

    z = np.asarray(depth, np.float64)
    if z.shape != (cam.size[1], cam.size[0]):
        raise ValueError(f"depth map of {z.shape[1]} x {z.shape[0]} px for camera {cam.name} of {cam.size[0]} x {cam.size[1]}")
    judge = np.isfinite(z) if mask is None else (np.asarray(mask, bool) & np.isfinite(z))
    ys, xs = np.nonzero(judge)
    if not len(xs):
        return np.zeros(0)
    X = _pixel_points(cam, xs, ys, z[ys, xs])
    if scene is None:
        scene = mesh_scene(vertices, faces)
    return scene.compute_distance(o3d.core.Tensor(X.astype(np.float32))).numpy().astype(np.float64)


def mesh_scene(vertices, faces):
    """An Open3D ``RaycastingScene`` holding one triangle mesh (float32 vertices), for distance queries."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)), o3d.core.Tensor(np.asarray(faces, np.uint32)))
    return scene


def near_depth_steps(depth, *, step_mm: float = 2.0, radius_px: float = 4.0):
    """Pixels of a true depth map within ``radius_px`` of a depth step or of the surface's edge.

    Where the surface steps back (an occluding profile such as the nose or
    the lips seen from the side, or the face's silhouette) a matching window
    straddles both sides, and depth errors of many millimetres collect in a
    band a few pixels wide; the judging figures report that band apart.

    Parameters
    ----------
    depth : float [H, W]
        True depth, mm; NaN where no surface is seen.
    step_mm : float, keyword-only
        A pixel lies on a step when a pixel of its 3 x 3 neighbourhood is
        farther than this in depth, or has no surface.
    radius_px : float, keyword-only
        Euclidean distance from the nearest step pixel, pixels.

    Returns
    -------
    bool [H, W]
        True at the surface's pixels within ``radius_px`` of a step pixel (step pixels included).
    """
    from scipy import ndimage

    z = np.asarray(depth, np.float64)
    seen = np.isfinite(z)
    far = np.where(seen, z, np.inf)  # no surface: infinitely far
    deepest = ndimage.maximum_filter(far, size=3, mode="nearest")
    with np.errstate(invalid="ignore"):
        step = seen & (deepest - far > step_mm)
    if not step.any():
        return np.zeros(z.shape, bool)
    return seen & (ndimage.distance_transform_edt(~step) <= radius_px)
