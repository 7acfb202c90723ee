"""Writing a rendered take folder: the talking face through the two-pod rig, with truth.

Layout (see ``docs/take.md``; paths from :class:`lipcap.take.Take`)::

    TAKE/take.json                       fps, frames, cameras, sizes, seed, sensor settings, complete
    TAKE/images/<camera>/<frame>.png
    TAKE/phones/<sentence>.phn           TIMIT phone labels, times from the sentence start
    TAKE/truth/rig.yaml                  the true calibration (no TAKE/rig.yaml: the stages get the
                                         calibrated one, or --rig TAKE/truth/rig.yaml to judge against truth)
    TAKE/truth/mesh/                     the rendered mesh sequence (shared format, rig frame)
    TAKE/truth/reference.npy             [V, 3] float64 the reference face texture and markers sit on
    TAKE/truth/depth/<camera>/<frame>.npy   float32 [H, W] camera z (mm), distorted grid, NaN = none
    TAKE/truth/markers.json              ids, kinds, sizes, attachment (triangle, barycentrics)
    TAKE/truth/markers_3d.npy            float64 [F, M, 3] rig mm
    TAKE/truth/markers_uv/<camera>.npy   float64 [F, M, 2] pixels (distortion included)
    TAKE/truth/markers_visible/<camera>.npy  bool [F, M]
    TAKE/truth/projectors.yaml           projector poses, intrinsics, pattern parameters

Rendering runs one pure task per frame (:func:`render_frame_task`, inputs and
outputs addressed by path) through :func:`lipcap.parallel.run_tasks`; a frame
is finished when its visibility record is written (last), so an interrupted
take resumes at the first unfinished frame.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import shutil
from pathlib import Path

import numpy as np

from lipcap.atomic import load_json, load_npy, remove_artefact, save_json, save_npy
from lipcap.errors import LipcapError
from lipcap.take import Take

__all__ = ["render_take", "mesh_content_key", "render_frame_task", "render_frame_set", "bench_render", "TAKE_FORMAT"]

TAKE_FORMAT = "lipcap-take"
#: 2: the true calibration under truth/ (version 1 kept it at TAKE/rig.yaml)
TAKE_VERSION = 2


def _write_image(path, img):
    from sample_rigs.boards import _write_png

    _write_png(path, img)


def mesh_content_key(path) -> str | None:
    """A key of a mesh sequence folder's content, or ``None`` where it is no folder.

    Each file (hidden ones aside) counts by its name, size and first and last
    MiB: cheap for a long ``vertices.npy``, and a regenerated sequence (other
    sentences, other motion) changes it, while copying the folder does not.
    """
    root = Path(path)
    if not root.is_dir():
        return None
    h = hashlib.blake2b(digest_size=16)
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if any(part.startswith(".") for part in rel.parts) or not p.is_file():
            continue
        size = p.stat().st_size
        h.update(f"{rel.as_posix()}\0{size}\0".encode())
        with open(p, "rb") as f:
            h.update(f.read(1 << 20))
            if size > 1 << 20:
                f.seek(max(1 << 20, size - (1 << 20)))
                h.update(f.read())
    return h.hexdigest()


def _reference(vertices0, faces, groups, subject: int = 0):
    """The reference face: the generator's face of ``subject`` when the mesh is its topology, else frame 0."""
    from sample_rigs.face import build_face
    from sample_rigs.markers import vermilion_outline

    try:
        face = build_face(n_vertices=len(vertices0), subject=subject)
    except Exception:  # noqa: BLE001 - any other topology: fall back to the first frame
        face = None
    if face is not None and face.faces.shape == faces.shape and np.array_equal(face.faces, faces):
        return face.vertices.astype(np.float64), face.groups, vermilion_outline(face)
    return np.asarray(vertices0, np.float64), groups, None


def _generated_subject(mesh) -> int:
    """The talker of a mesh sequence written by :func:`sample_rigs.speech.generate` (0: the base face)."""
    try:
        gen = load_json(Path(mesh) / "meta.json").get("generator", {})
    except LipcapError:
        return 0
    s = gen.get("subject", 0) if isinstance(gen, dict) else 0
    return s if isinstance(s, int) and not isinstance(s, bool) and s >= 0 else 0


def _truncate_sequence(src, dst, n_frames):
    """Copy the first ``n_frames`` of mesh sequence ``src`` to ``dst`` (sentences and phones trimmed)."""
    from lipcap.meshseq import MeshSequence, MeshSequenceWriter
    from lipcap.phones import Phone

    seq = MeshSequence(src)
    extras = {name: seq.extra(name) for name in seq.extras()}
    w = MeshSequenceWriter(dst, seq.faces, seq.groups, fps=seq.fps, meta={"source": str(src), "frames_of_source": seq.n_frames})
    try:
        for s in seq.sentences:
            if s.start >= n_frames:
                break
            stop = min(s.stop, n_frames)
            end_t = (stop - s.start) / seq.fps
            phones = [Phone(p.start, min(p.end, end_t), p.label) for p in seq.phones(s.id) if p.start < end_t - 1e-9]
            w.begin_sentence(s.id, text=s.text, phones=phones)
            for a in range(s.start, stop, 256):
                b = min(stop, a + 256)
                w.append(np.asarray(seq.vertices[a:b]), **{k: np.asarray(v[a:b]) for k, v in extras.items()})
        return w.close()
    except BaseException:
        w.abort()
        raise


def _context(take: str):
    """Everything a frame task needs, loaded once per worker process (and per take.json version)."""
    return _context_cached(take, Take(take).take_json.stat().st_mtime_ns)


@functools.lru_cache(maxsize=2)
def _context_cached(take: str, _version: int):
    from lipcap.meshseq import MeshSequence
    from lipcap.rigfile import read_rig
    from sample_rigs.markers import MarkerSet
    from sample_rigs.rig import read_projectors
    from sample_rigs.realism import Realism
    from sample_rigs.sensor import Sensor

    t = Take(take)
    truth = t.truth
    info = load_json(t.take_json)
    seq = MeshSequence(truth.mesh)
    outline = truth.lip_outline
    return {
        "info": info,
        "rig": read_rig(truth.rig),
        "projectors": list(read_projectors(truth.projectors).values()),
        "markers": MarkerSet.from_json(load_json(truth.markers), source=str(truth.markers)),
        "reference": load_npy(truth.reference),
        "outline": load_npy(outline) if outline.exists() else None,
        "seq": seq,
        "faces": np.asarray(seq.faces),
        "sensors": {"ir": Sensor(**info["ir_sensor"]), "colour": Sensor(**info["colour_sensor"])},
        "realism": Realism.from_dict(info["realism"]) if "realism" in info else Realism.off(),
        "lip_weight": _lip_weight(seq),
    }


def _lip_weight(seq):
    """Per vertex, 1 on the mesh's ``lips`` group (their scattering and gloss); ``None`` without one."""
    if "lips" not in seq.groups:
        return None
    w = np.zeros(seq.n_vertices)
    w[np.asarray(seq.groups["lips"], np.int64)] = 1.0
    return w


def render_frame_set(vertices, faces, rig, projectors, *, reference=None, markers=None, lip_outline=None,
                     supersample: int = 2, sensors=None, seed=(0, 0), realism=None, neighbours=(None, None),
                     lip_weight=None, fps: float = 60.0):
    """Render one frame through every camera of the rig.

    Parameters
    ----------
    vertices : ndarray [V, 3]
        The face at this frame (rig mm).
    faces : ndarray [T, 3]
    rig : lipcap.rigfile.Rig
    projectors : list of sample_rigs.rig.Projector
    reference : ndarray [V, 3], optional
        The reference face (skin texture and markers); default ``vertices``.
    markers : sample_rigs.markers.MarkerSet, optional
    lip_outline : ndarray [K, 3], optional
    supersample : int
    sensors : dict ``{"ir": Sensor, "colour": Sensor}``, optional
        ``None``: ideal float images.
    seed : tuple of int
        Noise seed (take seed, frame); each camera adds its index.
    realism : sample_rigs.realism.Realism, optional
        The IR cameras' skin and camera effects (``None``: clean renders).
    neighbours : (ndarray [V, 3] or None, ndarray [V, 3] or None)
        The previous and next frames' vertices (the motion during the shutter).
    lip_weight : ndarray [V], optional
        1 on the lips' group.
    fps : float

    Returns
    -------
    dict of camera name to (image, depth)
    """
    from sample_rigs.render import make_scene, render_colour, render_ir

    scene = make_scene(vertices, faces)
    subframes = None
    if realism is not None and realism.motion_blur:
        from sample_rigs.realism import shutter_vertices

        ir = [c for c in rig.cameras.values() if c.kind == "ir"]
        subframes = [(v, scene if v is vertices else make_scene(v, faces))
                     for v in shutter_vertices(vertices, *neighbours, ir, realism, fps)]
    out = {}
    for ci, (name, cam) in enumerate(rig.cameras.items()):
        rng = np.random.default_rng([*seed, ci])
        sensor = None if sensors is None else sensors[cam.kind]
        if cam.kind == "ir":
            out[name] = render_ir(cam, vertices, faces, projectors, scene=scene, supersample=supersample, sensor=sensor, rng=rng,
                                  realism=realism, lip_weight=lip_weight, subframes=subframes, realism_seed=(int(seed[0]), ci))
        else:
            out[name] = render_colour(cam, vertices, faces, rest_vertices=reference, markers=markers, lip_outline=lip_outline,
                                      scene=scene, supersample=supersample, sensor=sensor, rng=rng)
    return out, scene


def render_frame_task(task) -> int:
    """Render frame ``task["frame"]`` of take ``task["take"]``: images, depth maps, marker visibility."""
    from sample_rigs.markers import marker_positions, marker_visibility
    from sample_rigs.render import vertex_normals

    root = Take(task["take"])
    i = int(task["frame"])
    ctx = _context(str(root.root))
    info, rig, faces = ctx["info"], ctx["rig"], ctx["faces"]
    seq = ctx["seq"]
    verts = np.asarray(seq.vertices[i], np.float64)
    near = tuple(np.asarray(seq.vertices[j], np.float64) if 0 <= j < seq.n_frames else None for j in (i - 1, i + 1))
    images, scene = render_frame_set(verts, faces, rig, ctx["projectors"], reference=ctx["reference"], markers=ctx["markers"],
                                     lip_outline=ctx["outline"], supersample=int(info["supersample"]), sensors=ctx["sensors"],
                                     seed=(int(info["seed"]), i), realism=ctx["realism"], neighbours=near,
                                     lip_weight=ctx["lip_weight"], fps=float(seq.fps))
    for name, (img, depth) in images.items():
        _write_image(root.image(name, i), img)
        save_npy(root.truth.depth(name, i), depth)
    ms = ctx["markers"]
    vis = np.zeros((len(rig.cameras), len(ms)), bool)
    if len(ms):
        X = marker_positions(ms, verts, faces)
        vn = vertex_normals(verts, faces)
        n = np.einsum("mk,mkj->mj", ms.bary, vn[faces[ms.triangle]])
        for ci, cam in enumerate(rig.cameras.values()):
            vis[ci] = marker_visibility(ms, X, n, cam, scene)
    save_npy(root.truth.visible(i), vis)  # last: the frame is finished
    return i


#: The rendered talker unless told otherwise: another individual than the base face
#: (subject 0) that registration templates are wrapped from.
DEFAULT_SUBJECT = 1


def render_take(out, *, seconds: float, width: int = 1280, height: int = 1024, seed: int = 0, ir_sensor=None,
                colour_sensor=None, n_markers: int = 36, supersample: int = 1, mesh=None, jobs=None, executor=None,
                progress: bool = True, realism=None, subject: int = DEFAULT_SUBJECT) -> Path:
    """Render a take: the talking face through the rig, with its truth (resumable).

    Parameters
    ----------
    out : path-like
        The take folder. An unfinished take with the same settings resumes;
        a folder holding anything else is refused.
    seconds : float
        Take length; ``round(seconds * fps)`` frames.
    width, height : int
        IR image size (colour cameras: :func:`sample_rigs.rig.colour_size`).
    seed : int
        Generator sentences, projector patterns, markers and noise.
    ir_sensor, colour_sensor : sample_rigs.sensor.Sensor, optional
        Defaults: :class:`~sample_rigs.sensor.Sensor` (8-bit).
    n_markers : int
        Point markers (plus the lip-outline contour).
    supersample : int
        ``s x s`` samples per pixel.
    mesh : path-like, optional
        A mesh sequence (face frame, mm) to render instead of generating one
        with :func:`sample_rigs.speech.generate`.
    subject : int
        The talker's identity (:func:`sample_rigs.face.build_face`; 0 is the
        base face). With ``mesh``, the subject its generator recorded is
        used instead.
    jobs, executor : parallelism over frames (:func:`lipcap.parallel.run_tasks`).
    realism : sample_rigs.realism.Realism, optional
        The IR renders' skin and camera effects (default: ``Realism()``, real
        capture; ``Realism.off()``: the clean renders). Recorded in take.json.

    Returns
    -------
    Path of the take folder.
    """
    from lipcap.meshseq import MeshSequence
    from lipcap.parallel import raise_first_failure, run_tasks
    from lipcap.phones import write_phn
    from lipcap.rigfile import write_rig
    from sample_rigs.markers import marker_positions, place_markers
    from sample_rigs.rig import default_rig, write_projectors
    from sample_rigs.sensor import Sensor

    out = Path(out)
    ws = Take(out)
    truth = ws.truth
    if seconds <= 0:
        raise LipcapError(f"seconds must be positive, not {seconds}")
    if n_markers < 0:
        raise LipcapError(f"the number of markers must be >= 0, not {n_markers}")
    if isinstance(subject, bool) or int(subject) != subject or subject < 0:
        raise LipcapError(f"the subject must be a non-negative integer, not {subject!r}")
    if mesh is not None:
        subject = _generated_subject(mesh)
    from sample_rigs.realism import Realism

    ir_sensor = Sensor() if ir_sensor is None else ir_sensor
    realism = Realism() if realism is None else realism
    colour_sensor = Sensor(**{**ir_sensor.to_dict(), "bits": 8}) if colour_sensor is None else colour_sensor
    rig, projectors = default_rig(width, height, seed=seed)
    settings = {
        "format": TAKE_FORMAT, "version": TAKE_VERSION, "seconds": float(seconds), "seed": int(seed), "width": int(width),
        "height": int(height), "supersample": int(supersample), "n_point_markers": int(n_markers),
        "mesh_source": str(Path(mesh).resolve()) if mesh else "sample_rigs.speech.generate",
        # the path alone would let a take rendered from an earlier sequence at that path pass as this one
        "mesh_key": mesh_content_key(mesh) if mesh else None,
        "ir_sensor": ir_sensor.to_dict(), "colour_sensor": colour_sensor.to_dict(), "realism": realism.to_dict(),
        "cameras": rig.names, "sizes": {n: list(c.size) for n, c in rig.cameras.items()},
        "pairs": [list(p) for p in rig.pairs], "depth_grid": "distorted",
        "mesh_frame": "rig (identity face -> rig transform)", "subject": int(subject),
    }
    meta_path = ws.take_json
    if meta_path.exists():
        old = load_json(meta_path)
        same = {k: old.get(k) for k in settings} == settings
        if not same:
            diff = sorted(k for k in settings if old.get(k) != settings[k])
            raise LipcapError(f"{out}: holds a take with other settings ({', '.join(diff)}); choose another --out or delete it")
        if old.get("complete"):
            return out
    else:
        if out.exists() and any(p.name != ws.work.name for p in out.iterdir()):
            raise LipcapError(f"{out}: exists and is not a take; choose an empty or new folder")
        save_json(meta_path, {**settings, "complete": False})  # first: the folder is now this take

    # 1. the motion: the generator's sequence (or the given one), cut to length, in truth/mesh
    mesh_dir = truth.mesh
    if not (mesh_dir / "meta.json").exists():
        if mesh is None:
            from sample_rigs.speech import generate

            src = generate(ws.work / "generated", seconds=seconds, seed=seed, progress=progress, subject=subject)
        else:
            src = Path(mesh)
        src_seq = MeshSequence(src)
        n = int(round(seconds * src_seq.fps))
        if src_seq.n_frames < n:
            raise LipcapError(f"{src}: has {src_seq.n_frames} frames, {n} needed for {seconds:g} s")
        _truncate_sequence(src, mesh_dir, n)
        if mesh is None:  # the generated recording is lipcap's own, proven by its manifest
            remove_artefact(src, "mesh sequence")
            with contextlib.suppress(OSError):
                ws.work.rmdir()
    seq = MeshSequence(mesh_dir)
    n = seq.n_frames
    faces = np.asarray(seq.faces)

    # 2. the static truth: calibration, projectors, reference face, markers, phones
    if "frames" not in load_json(meta_path):
        # the true calibration is truth like the rest: a stage reads the calibrated rig instead
        write_rig(truth.rig, rig, comment="true calibration of a rendered lipcap take")
        write_projectors(truth.projectors, projectors)
        ref, groups, outline = _reference(np.asarray(seq.vertices[0]), faces, seq.groups, subject)
        save_npy(truth.reference, ref)
        if outline is not None:
            save_npy(truth.lip_outline, outline)
        ms = place_markers(ref, faces, groups, n_points=n_markers, seed=seed, outline=outline)
        save_json(truth.markers, ms.to_json())
        X = np.concatenate([marker_positions(ms, np.asarray(seq.vertices[a:a + 256]), faces) for a in range(0, n, 256)])
        save_npy(truth.markers_3d, X)
        for name, cam in rig.cameras.items():
            uv = cam.project(X.reshape(-1, 3)).reshape(n, len(ms), 2) if len(ms) else np.zeros((n, 0, 2))
            save_npy(truth.markers_uv(name), uv)
        for s in seq.sentences:
            write_phn(ws.phones(s.id), seq.phones(s.id))
        save_json(meta_path, {**settings, "fps": seq.fps, "frames": n, "sentences": [s.id for s in seq.sentences],
                              "complete": False})

    # 3. every frame, in parallel
    todo = [{"take": str(out.resolve()), "frame": i} for i in range(n) if not truth.visible(i).exists()]
    results = run_tasks(render_frame_task, todo, executor=executor, jobs=jobs, desc="frames", progress=progress)
    raise_first_failure(results, lambda t, n: f"{out}: frame {t['frame']} failed to render; "
                                              f"{n} frame(s) unfinished, rerun to resume")

    # 4. assemble the per-frame marker visibility, then mark the take complete
    vis = np.stack([load_npy(truth.visible(i)) for i in range(n)])  # [F, C, M]
    for ci, name in enumerate(rig.names):
        save_npy(truth.markers_visible(name), vis[:, ci])
    info = load_json(meta_path)
    info["complete"] = True
    save_json(meta_path, info)
    shutil.rmtree(truth.visible_dir, ignore_errors=True)
    return out


def bench_render(*, width: int = 1280, height: int = 1024, frames: int = 3, supersample: int = 1,
                 compare_supersample: int = 2, take_seconds: float = 0.0, jobs=None) -> dict:
    """Time frame sets (all six cameras) at full resolution.

    Returns a dict with ``seconds_per_frame_set`` (at ``supersample``), the
    same at ``compare_supersample`` (``seconds_per_frame_set_supersample<k>``),
    first-frame times, process CPU seconds per frame set (all threads; robust
    to other load on the machine), the lens inversion of one camera's pixels
    with numba and with the NumPy baseline, ``peak_rss_mb``, the 1-second take
    estimate and, with ``take_seconds``, the wall time of a real take rendered
    with ``jobs`` processes (``take_seconds_wall``).
    """
    import time
    import tempfile

    from lipcap.benchutil import PeakMemory, Timer, peak_rss_mb
    from lipcap.meshseq import MeshSequence
    from lipcap.parallel import default_jobs
    from sample_rigs.markers import place_markers
    from sample_rigs.render import _pixel_rays_cached, pixel_grid, undistort_normalised
    from sample_rigs.rig import default_rig
    from sample_rigs.sensor import Sensor
    from sample_rigs.speech import generate

    rig, projectors = default_rig(width, height)
    projectors = list(projectors.values())
    sensors = {"ir": Sensor(), "colour": Sensor()}
    with tempfile.TemporaryDirectory() as tmp:
        seq = MeshSequence(generate(Path(tmp) / "seq", seconds=max(frames, 1) / 60.0, progress=False))
        faces = np.asarray(seq.faces)
        V = np.asarray(seq.vertices[: frames], np.float64)
    ref, groups, outline = _reference(V[0], faces, seq.groups)
    ms = place_markers(ref, faces, groups, outline=outline)
    cam = rig["left_ir0"]
    uv = pixel_grid(cam.size, supersample)
    undistort_normalised(uv[:1, :1], cam, method="numba")  # load the compiled kernel first
    with Timer() as t_nb:
        undistort_normalised(uv, cam, method="numba")
    with Timer() as t_np:
        undistort_normalised(uv, cam, method="numpy")
    res = {"width": width, "height": height, "cameras": len(rig.cameras), "supersample": supersample,
           "frames_timed": frames, "jobs_available": default_jobs(),
           "lens_inversion_numba_seconds": t_nb.seconds, "lens_inversion_numpy_seconds": t_np.seconds}
    runs = [(supersample, "seconds_per_frame_set")]
    if compare_supersample and compare_supersample != supersample:
        runs.append((compare_supersample, f"seconds_per_frame_set_supersample{compare_supersample}"))
    for ss, key in runs:
        _pixel_rays_cached.cache_clear()
        with Timer() as t_first:
            render_frame_set(V[0], faces, rig, projectors, reference=ref, markers=ms, lip_outline=outline,
                             supersample=ss, sensors=sensors)
        times, cpu = [], []
        with PeakMemory() as mem:
            for f in range(frames):
                c0 = time.process_time()
                with Timer() as t:
                    render_frame_set(V[f], faces, rig, projectors, reference=ref, markers=ms, lip_outline=outline,
                                     supersample=ss, sensors=sensors, seed=(0, f))
                times.append(t.seconds)
                cpu.append(time.process_time() - c0)
        res[key] = float(np.median(times))
        res[key.replace("seconds_per_frame_set", "cpu_seconds_per_frame_set")] = float(np.median(cpu))
        res[key.replace("seconds_per_frame_set", "first_frame_set_seconds")] = t_first.seconds
        res[key.replace("seconds_per_frame_set", "peak_mb")] = mem.peak_mb
    # Open3D already casts rays on every core, so frames in parallel processes do not divide
    # this further: the serial figure is the honest estimate of a 60-frame take
    res["estimated_1s_take_seconds"] = 60 * res["seconds_per_frame_set"]
    if take_seconds > 0:
        with tempfile.TemporaryDirectory() as tmp, Timer() as t_take:
            render_take(Path(tmp) / "take", seconds=take_seconds, width=width, height=height, supersample=supersample,
                        jobs=jobs, progress=False)
        res["take_seconds"] = float(take_seconds)
        res["take_seconds_wall"] = t_take.seconds
    res["peak_rss_mb"] = peak_rss_mb()
    return res
