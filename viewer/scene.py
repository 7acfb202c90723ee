"""The scene: one pyvista plotter with a panel per sequence (and the manifold), updated in place.

A :class:`Scene` builds its actors once; :meth:`Scene.set_frame` writes the
shown frame's vertices into the meshes' point arrays (and the error into
their scalars) without making new actors, so playback and video export
cost one render per frame. Mesh panels share one camera (linked views):
panel ``k`` shows the same timeline frame as panel 0, from the same
viewpoint.
"""

from __future__ import annotations

import numpy as np

from lipcap.errors import LipcapError
from viewer.backend import check_render_window, configure_offscreen
from viewer.errormap import sequence_error_range, vertex_error
from viewer.timeline import Timeline

__all__ = ["Scene", "SKIN", "BACKGROUND"]

SKIN = (0.86, 0.70, 0.62)
BACKGROUND = (0.12, 0.12, 0.14)
ERROR_CMAP = "inferno"


def add_label(plotter, text: str, corner: str, *, font_size: int, color=(1.0, 1.0, 0.95)):
    """A fixed-size text label in a corner of the active panel; update it with ``.SetInput(text)``.

    A plain ``vtkTextActor`` at a fixed font size: unlike a corner annotation
    it does not search for a font size that fits on every render.
    """
    from vtkmodules.vtkRenderingCore import vtkTextActor  # lazy: VTK is loaded after configure_offscreen

    actor = vtkTextActor()
    actor.SetInput(text)
    prop = actor.GetTextProperty()
    prop.SetFontSize(int(font_size))
    prop.SetColor(*color)
    prop.SetFontFamilyToArial()
    top = corner.startswith("upper")
    right = corner.endswith("right")
    prop.SetVerticalJustificationToTop() if top else prop.SetVerticalJustificationToBottom()
    prop.SetJustificationToRight() if right else prop.SetJustificationToLeft()
    coord = actor.GetPositionCoordinate()
    coord.SetCoordinateSystemToNormalizedViewport()
    coord.SetValue(0.985 if right else 0.015, 0.975 if top else 0.02)
    plotter.add_actor(actor, reset_camera=False)
    return actor


def _vtk_faces(faces) -> np.ndarray:
    f = np.asarray(faces, dtype=np.int64)
    return np.hstack([np.full((f.shape[0], 1), 3, np.int64), f]).ravel()


class Scene:
    """Panels of mesh sequences (and optionally the manifold) in one render window.

    Parameters
    ----------
    sequences : list of MeshSequence
        One panel each, left to right, one topology (see
        :func:`viewer.timeline.open_sequences`).
    error : bool, keyword-only
        Colour panels 2.. by the per-vertex distance (mm) to panel 1, with a
        scale bar; panel 1 is the reference.
    error_max_mm : float, optional, keyword-only
        Upper limit of the error colour scale; by default the largest error
        over the whole timeline (at least 0.1 mm, so a perfect match shows
        as the bottom colour rather than an undefined scale).
    manifold : viewer.manifold_panel.ManifoldView, optional, keyword-only
        Adds a last panel with the manifold's first three dimensions and the
        current frame's point.
    window_size : (int, int), keyword-only
        Width and height of the whole window in pixels (even numbers, for video).
    off_screen : bool, keyword-only
    titles : list of str, optional, keyword-only
        Panel titles (the sequence folder names by default).
    text : bool, keyword-only
        Show the sentence, time, frame and current phone in each panel.
    focus : {"face", "lips"}, keyword-only
        Frame the whole mesh, or the ``lips`` vertex group.
    """

    def __init__(
        self,
        sequences,
        *,
        error: bool = False,
        error_max_mm: float | None = None,
        manifold=None,
        window_size=(1280, 720),
        off_screen: bool = True,
        titles=None,
        text: bool = True,
        focus: str = "face",
    ):
        configure_offscreen(off_screen=off_screen)
        import pyvista as pv  # lazy: after configure_offscreen, which pyvista reads when it loads

        self.sequences = list(sequences)
        if error and len(self.sequences) < 2:
            raise LipcapError("an error map needs two sequences: the reference first, then the one to compare")
        w, h = (int(window_size[0]), int(window_size[1]))
        if w < 16 or h < 16:
            raise LipcapError(f"window size {w}x{h} is too small")
        self.window_size = (w + (w % 2), h + (h % 2))
        self.timeline = Timeline(self.sequences)
        self.error = bool(error)
        self.manifold = manifold
        n_mesh = len(self.sequences)
        n_panels = n_mesh + (1 if manifold is not None else 0)
        self.plotter = pl = pv.Plotter(
            off_screen=off_screen, window_size=self.window_size, shape=(1, n_panels), border=False
        )
        try:
            pl.set_background(BACKGROUND)
            self.meshes = []
            self.texts = []
            self._shown = [-1] * n_mesh
            self.frame = -1
            titles = list(titles) if titles is not None else [s.path.name for s in self.sequences]

            if self.error:
                if error_max_mm is None:
                    error_max_mm = 0.0
                    fa = self.timeline.frame_map(0)
                    for k in range(1, n_mesh):
                        fb = self.timeline.frame_map(k)
                        error_max_mm = max(error_max_mm, sequence_error_range(self.sequences[0], self.sequences[k], fa, fb))
                self.error_max_mm = max(float(error_max_mm), 0.1)
            else:
                self.error_max_mm = None

            font = max(10, int(round(self.window_size[1] / 40)))
            for k, seq in enumerate(self.sequences):
                pl.subplot(0, k)
                mesh = pv.PolyData(np.array(seq.vertices[0], dtype=np.float32), _vtk_faces(seq.faces))
                kwargs = dict(smooth_shading=True, specular=0.25, specular_power=20, diffuse=0.85, ambient=0.12)
                if self.error and k > 0:
                    mesh.point_data["error_mm"] = np.zeros(seq.n_vertices, np.float32)
                    pl.add_mesh(
                        mesh, scalars="error_mm", cmap=ERROR_CMAP, clim=(0.0, self.error_max_mm), show_scalar_bar=False, **kwargs
                    )
                    pl.add_scalar_bar(
                        title="mm", n_labels=5, fmt="%.2f" if self.error_max_mm < 1 else ("%.1f" if self.error_max_mm < 10 else "%.0f"), vertical=True, position_x=0.86, position_y=0.12,
                        width=0.1, height=0.62, title_font_size=font, label_font_size=font, unconstrained_font_size=True,
                    )
                else:
                    pl.add_mesh(mesh, color=SKIN, **kwargs)
                if text:
                    title = titles[k] if k < len(titles) else ""
                    if self.error and k > 0:
                        title += f"  (error to {titles[0]}, mm)" if titles else "  (error, mm)"
                    add_label(pl, title, "upper_left", font_size=font)
                    self.texts.append(add_label(pl, "", "lower_left", font_size=font))
                self.meshes.append(mesh)
                self._frame_camera(seq, focus)
            if n_mesh > 1:
                pl.link_views(list(range(n_mesh)))
            if manifold is not None:
                pl.subplot(0, n_mesh)
                manifold.add_to(pl, font_size=font)
        except BaseException:
            pl.close()  # no window left behind when the input turns out bad half-way
            raise
        self._shown_window = False
        self.set_frame(0)

    # -- camera -----------------------------------------------------------------------
    def _frame_camera(self, seq, focus: str) -> None:
        n = seq.n_frames
        sample = np.unique(np.linspace(0, n - 1, min(n, 32)).astype(int))
        if focus == "lips":
            idx = seq.group("lips")
            pts = np.asarray(seq.vertices[sample][:, idx]).reshape(-1, 3)
            margin = 0.6
        elif focus == "face":
            pts = np.asarray(seq.vertices[sample]).reshape(-1, 3)
            margin = 0.05
        else:
            raise LipcapError(f"focus must be 'face' or 'lips', not {focus!r}")
        lo, hi = pts.min(0), pts.max(0)
        pad = (hi - lo) * margin
        lo, hi = lo - pad, hi + pad
        # Front view in the face frame: camera on +z looking at the face, y up,
        # at the distance where the box (not its bounding sphere) fills the panel.
        n_panels = len(self.sequences) + (1 if self.manifold is not None else 0)
        aspect = self.window_size[0] / n_panels / self.window_size[1]
        cam = self.plotter.camera
        half = max((hi[1] - lo[1]) / 2, (hi[0] - lo[0]) / 2 / aspect, 1e-3)
        dist = half / np.tan(np.radians(cam.view_angle / 2)) + (hi[2] - lo[2]) / 2
        centre = (lo + hi) / 2
        cam.focal_point = tuple(centre)
        cam.position = tuple(centre + np.array([0.0, 0.0, dist]))
        cam.up = (0.0, 1.0, 0.0)
        self.plotter.renderer.ResetCameraClippingRange()

    # -- frames -----------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return self.timeline.n_frames

    @property
    def fps(self) -> float:
        return self.timeline.fps

    def set_frame(self, i: int) -> None:
        """Show timeline frame ``i`` in every panel (points, error, labels, manifold point)."""
        i = int(min(max(int(i), 0), self.n_frames - 1))
        tl = self.timeline
        ref = None
        for k, (seq, mesh) in enumerate(zip(self.sequences, self.meshes)):
            j = tl.frame_of(k, i)
            if j != self._shown[k]:
                mesh.points[:] = seq.vertices[j]
                mesh.GetPoints().Modified()
                self._shown[k] = j
            if self.error:
                if k == 0:
                    ref = mesh.points
                else:
                    vertex_error(mesh.points, ref, out=mesh.point_data["error_mm"])
                    mesh.GetPointData().GetArray("error_mm").Modified()
            if self.texts:
                self.texts[k].SetInput(tl.info(k, i).label())
        if self.manifold is not None:
            self.manifold.set_frame(tl.frame_of(0, i))
        self.frame = i

    def render(self) -> None:
        if not self._shown_window:
            self.plotter.show(auto_close=False, interactive=False)
            check_render_window(self.plotter.ren_win)
            self._shown_window = True
        self.plotter.render()

    def read_pixels(self, buf=None):
        """The rendered window as a bottom-up RGB array [H, W, 3] uint8 (OpenGL row order).

        Parameters
        ----------
        buf : vtkUnsignedCharArray, optional
            Reused between frames so that no new memory is allocated; the
            returned array is a view of it.
        """
        from vtkmodules.util.numpy_support import vtk_to_numpy  # lazy: VTK, as in __init__
        from vtkmodules.vtkCommonCore import vtkUnsignedCharArray

        w, h = self.plotter.ren_win.GetSize()
        if buf is None:
            buf = vtkUnsignedCharArray()
        self.plotter.ren_win.GetPixelData(0, 0, w - 1, h - 1, 0, buf, 0)
        return vtk_to_numpy(buf).reshape(h, w, 3), buf

    def image(self, i: int | None = None) -> np.ndarray:
        """Render timeline frame ``i`` (the current one by default); a top-down RGB copy [H, W, 3] uint8."""
        if i is not None:
            self.set_frame(i)
        self.render()
        img, _ = self.read_pixels()
        return np.ascontiguousarray(img[::-1])

    def close(self) -> None:
        self.plotter.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
