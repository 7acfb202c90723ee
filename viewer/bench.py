"""``lipcap bench view``: the viewer's offscreen video rate against a bare pyvista loop.

Both loops render the same 4,261-vertex mesh sequence at the same size with
smooth shading in one process, alternating, and the best of ``repeats``
runs of each is kept (the machine may be shared), and the median of the
ratios of each viewer run to the bare run just before it. The bare loop is the
least any offscreen renderer has to do per frame: replace the points,
render, read the image back, from the viewer's viewpoint; the viewer's loop
also draws the labels and encodes an H.264 file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from lipcap.benchutil import PeakMemory, Timer, emit
from lipcap.meshseq import write_mesh_sequence
from viewer.backend import configure_offscreen
from viewer.offscreen import write_video
from viewer.scene import Scene, _vtk_faces
from viewer.timeline import open_sequences

__all__ = ["talking_cap", "run_bench", "bare_loop"]


def talking_cap(n_frames: int, *, n_vertices: int = 4261, fps: float = 60.0, seed: int = 0):
    """A face-sized ellipsoidal cap with a mouth slit that opens and closes (for benchmarks and tests).

    Parameters
    ----------
    n_frames : int
    n_vertices : int, keyword-only
        Exact vertex count (at least about 200): a grid of about 51
        columns plus the duplicated vertices of the slit's upper lip.

    Returns
    -------
    vertices : ndarray [n_frames, V, 3] float32, mm (face frame)
    faces : ndarray [T, 3] int32
    groups : dict
        ``lips``, ``inner_lips``, ``upper_face``, ``jaw``.
    aperture_mm : ndarray [n_frames] float32
        Lip opening of each frame (0 = closed).
    """
    rng = np.random.default_rng(seed)
    ny = dup = nx = None
    for cols in sorted(range(9, 200), key=lambda c: abs(c - 51)):  # about 51 columns, a slit of 30-70% of the width
        for d in range(int(0.3 * cols), int(0.7 * cols)):
            if (n_vertices - d) % cols == 0 and (n_vertices - d) // cols >= 10:
                nx, ny, dup = cols, (n_vertices - d) // cols, d
                break
        if nx:
            break
    if nx is None:
        raise ValueError(f"cannot build a cap of {n_vertices} vertices")
    xs = np.linspace(-45.0, 45.0, nx)
    ys = np.linspace(-60.0, 50.0, ny)
    X, Y = np.meshgrid(xs, ys)
    Z = 35.0 * np.sqrt(np.clip(1 - (X / 52) ** 2 - (Y / 68) ** 2, 0.05, None))
    base = np.stack([X, Y, Z], -1).reshape(-1, 3)
    rm = int(np.argmin(np.abs(ys + 28.0)))  # the mouth row
    c0 = (nx - dup - 1) // 2
    c1 = c0 + dup + 1  # slit between columns c0 and c1 (corners shared)
    slit_cols = np.arange(c0 + 1, c1)
    lower_ids = rm * nx + slit_cols
    upper_ids = nx * ny + np.arange(dup)
    V0 = np.concatenate([base, base[lower_ids]])
    vid = np.arange(nx * ny).reshape(ny, nx)
    above = vid.copy()
    above[rm, slit_cols] = upper_ids  # the row as seen from the quads above the slit
    F = []
    for r in range(ny - 1):
        lo_row = above[r] if r == rm else vid[r]
        hi_row = vid[r + 1]
        for c in range(nx - 1):
            a, b, e, d = lo_row[c], lo_row[c + 1], hi_row[c + 1], hi_row[c]
            F += [[a, b, e], [a, e, d]]
    F = np.array(F, np.int32)
    t = np.arange(n_frames) / fps
    aperture = np.clip(12.0 * np.sin(2 * np.pi * 2.5 * t + rng.uniform(0, 0.3)), 0, None).astype(np.float32)
    wx = np.clip(1 - (V0[:, 0] / (0.55 * (xs[c1] - xs[c0]) + 1e-9)) ** 2, 0, None)
    dy = V0[:, 1] - ys[rm]
    is_upper = np.zeros(len(V0), bool)
    is_upper[upper_ids] = True
    is_upper |= dy > 1e-6
    fall = np.exp(-np.abs(dy) / 6.0) * wx
    jaw = (~is_upper) & (V0[:, 1] < ys[rm] + 1e-6)
    frames = np.repeat(V0[None].astype(np.float32), n_frames, 0)
    for i, a in enumerate(aperture):
        frames[i, is_upper, 1] += 0.3 * a * fall[is_upper]
        frames[i, jaw, 1] -= 0.7 * a * np.maximum(fall[jaw], 0.25 * wx[jaw] * (V0[jaw, 1] < ys[rm] - 6))
    lip_band = (np.abs(dy) < 8) & (np.abs(V0[:, 0]) < 0.6 * (xs[c1] - xs[c0]) + 4)
    groups = {
        "lips": np.flatnonzero(lip_band),
        "inner_lips": np.concatenate([lower_ids, upper_ids]),
        "upper_face": np.flatnonzero(V0[:, 1] > 5),
        "jaw": np.flatnonzero(jaw & (V0[:, 1] < ys[rm] - 6)),
    }
    return frames, F, groups, aperture


def bare_loop(vertices, faces, *, size=(1280, 720), camera=None) -> float:
    """Frames per second of the least offscreen loop: set points, render, read the image back.

    ``camera`` (position, focal point, view up, view angle) gives it the
    viewer's viewpoint, so both loops shade the same pixels.
    """
    import pyvista as pv  # lazy: pyvista and VTK take about a second to load

    configure_offscreen(off_screen=True)
    pl = pv.Plotter(off_screen=True, window_size=size)
    mesh = pv.PolyData(np.array(vertices[0]), _vtk_faces(faces))
    pl.add_mesh(mesh, smooth_shading=True)
    pl.view_xy()
    if camera is not None:
        pl.camera.position, pl.camera.focal_point, pl.camera.up, pl.camera.view_angle = camera
        pl.renderer.ResetCameraClippingRange()
    pl.show(auto_close=False)
    n = len(vertices)
    with Timer() as t:
        for i in range(n):
            mesh.points = vertices[i]
            pl.render()
            img = pl.screenshot(return_img=True)
    assert img.shape[:2] == (size[1], size[0])
    pl.close()
    return n / t.seconds


def _viewer_loop(seq_path, out, *, size, crf, preset):
    seqs = open_sequences([seq_path])
    scene = Scene(seqs, window_size=size, off_screen=True)
    scene.render()  # window and context made before the clock starts, as in the bare loop
    with Timer() as t:
        write_video(scene, out, crf=crf, preset=preset, progress=False)
    scene.close()
    return scene.n_frames / t.seconds


def run_bench(*, frames: int = 120, size=(1280, 720), repeats: int = 4, as_json: bool = False, crf: int = 18, preset: str = "ultrafast") -> int:
    import imageio_ffmpeg  # lazy: locates the ffmpeg binary

    verts, faces, groups, aperture = talking_cap(frames)
    result = {"n_vertices": int(verts.shape[1]), "n_faces": int(faces.shape[0]), "frames": int(frames),
              "width_px": int(size[0]), "height_px": int(size[1]), "encoder": f"libx264 -preset {preset} -crf {crf}"}
    fps_viewer, fps_bare = [], []
    with tempfile.TemporaryDirectory(prefix="lipcap-bench-view-") as d:
        seq = write_mesh_sequence(Path(d) / "cap", verts, faces, groups, extras={"aperture_mm": aperture})
        out = Path(d) / "cap.mp4"
        with Scene(open_sequences([seq]), window_size=size) as sc:
            cam = sc.plotter.camera
            camera = (cam.position, cam.focal_point, cam.up, cam.view_angle)
        with PeakMemory() as mem:
            for _ in range(max(1, repeats)):
                fps_bare.append(bare_loop(verts, faces, size=size, camera=camera))
                fps_viewer.append(_viewer_loop(seq, out, size=size, crf=crf, preset=preset))
        meta = imageio_ffmpeg.count_frames_and_secs(str(out))
        result["video_frames"] = int(meta[0])
        result["video_bytes"] = int(out.stat().st_size)
    result["fps"] = round(max(fps_viewer), 2)
    result["bare_fps"] = round(max(fps_bare), 2)
    result["ratio"] = round(result["fps"] / result["bare_fps"], 3)
    # each viewer run against the bare run just before it: robust to load that drifts during the run
    result["paired_ratio_median"] = round(float(np.median(np.array(fps_viewer) / np.array(fps_bare))), 3)
    result["floor_ratio"] = 0.75
    result["meets_floor"] = bool(result["ratio"] >= 0.75)
    result["fps_runs"] = [round(v, 2) for v in fps_viewer]
    result["bare_fps_runs"] = [round(v, 2) for v in fps_bare]
    result["peak_mb"] = round(mem.peak_mb, 1)
    result["load_average_1min"] = round(os.getloadavg()[0], 2)  # other work on the machine (2 cores: > 2 is contention)
    result["cpu_count"] = os.cpu_count()
    emit(result, as_json)
    return 0
