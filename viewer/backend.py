"""Choosing VTK's OpenGL window: a screen when there is one, EGL offscreen otherwise.

VTK 9.4+ wheels carry X11, EGL and OSMesa render windows and pick one at run
time. Without a display the X11 window is tried first and fails with a
warning; :func:`configure_offscreen` asks for EGL (Mesa's ``libEGL``, which
renders in software with llvmpipe) or OSMesa before any window exists, so a
machine without a screen or Xvfb renders silently.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

from lipcap.errors import LipcapError

__all__ = ["has_display", "configure_offscreen", "offscreen_backend", "check_render_window", "NO_OPENGL_HELP"]

NO_OPENGL_HELP = (
    "no OpenGL for offscreen rendering: install Mesa's EGL (Debian/Ubuntu: libegl1 libegl-mesa0) "
    "or OSMesa (libosmesa6), or run under xvfb-run"
)
_chosen: str | None = None  # what configure_offscreen put in VTK_DEFAULT_OPENGL_WINDOW, if anything


def has_display() -> bool:
    """Whether an interactive window can be opened (X11/Wayland, or macOS/Windows)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def offscreen_backend() -> str | None:
    """The VTK render-window class to use offscreen on this machine, or ``None`` for VTK's choice.

    EGL when Mesa's (or a GPU driver's) ``libEGL`` is present, else OSMesa when
    ``libOSMesa`` is, else ``None``.
    """
    if sys.platform in ("darwin", "win32"):
        return None
    if ctypes.util.find_library("EGL"):
        return "vtkEGLRenderWindow"
    if ctypes.util.find_library("OSMesa"):
        return "vtkOSOpenGLRenderWindow"
    return None


def configure_offscreen(*, off_screen: bool) -> None:
    """Prepare VTK's window choice before the first window is made.

    With ``off_screen`` and no display, select EGL or OSMesa (unless the user
    set ``VTK_DEFAULT_OPENGL_WINDOW``); a one-line :class:`LipcapError` on
    Linux when neither library exists. Interactive use keeps VTK's default.
    """
    global _chosen
    current = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW")
    if not off_screen:
        # an on-screen window after an offscreen one in this process: undo our own choice only
        if _chosen is not None and current == _chosen:
            del os.environ["VTK_DEFAULT_OPENGL_WINDOW"]
            _chosen = None
        return
    if has_display() or current:
        return
    choice = offscreen_backend()
    if choice is None and sys.platform.startswith("linux"):
        # no screen, no EGL, no OSMesa: VTK would try X11 and fail (or crash); say what to install
        raise LipcapError(NO_OPENGL_HELP)
    if choice:
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = choice
        _chosen = choice


def check_render_window(ren_win) -> None:
    """Raise a one-line :class:`LipcapError` when the window has no working OpenGL context."""
    try:
        ok = bool(ren_win.SupportsOpenGL())
    except Exception:  # noqa: BLE001 - any failure here means no usable context
        ok = False
    if not ok:
        raise LipcapError(NO_OPENGL_HELP)
