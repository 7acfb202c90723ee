"""Interactive playback of a :class:`viewer.scene.Scene` in a window.

Playback follows the wall clock: on every timer tick the frame due at the
current time (``start + elapsed * fps * speed``) is shown, so where
rendering is slower than the sequence's rate (software OpenGL) frames are
dropped and the motion keeps its real speed; with a GPU every frame is
shown. The timer ticks at twice the playback rate.
"""

from __future__ import annotations

import time

import numpy as np

from viewer.scene import add_label

__all__ = ["Player", "Clock"]


class Clock:
    """Which frame is due: a play/pause clock over a list of timeline frames.

    Parameters
    ----------
    n : int
        Number of playable positions (indices into the frame list).
    fps : float
        Positions per second at speed 1.
    speed : float, keyword-only
    loop : bool, keyword-only
        Wrap around at the end (else stop on the last position).
    now : callable, keyword-only
        Seconds from a monotonic clock (injectable for tests).
    """

    def __init__(self, n: int, fps: float, *, speed: float = 1.0, loop: bool = True, now=time.perf_counter):
        self.n = int(n)
        self.fps = float(fps)
        self.speed = float(speed)
        self.loop = bool(loop)
        self.now = now
        self.playing = False
        self._pos0 = 0.0
        self._t0 = self.now()
        self.position = 0

    def _advance(self) -> float:
        return self._pos0 + (self.now() - self._t0) * self.fps * self.speed

    def due(self) -> int:
        """The position to show now (advancing when playing)."""
        if self.playing:
            p = int(np.floor(self._advance() + 1e-9))
            if p >= self.n:
                if self.loop:
                    p %= self.n
                else:
                    p = self.n - 1
                    self.playing = False
                    self._pos0 = float(p)
            self.position = p
        return self.position

    def seek(self, position: int) -> None:
        self.position = int(min(max(position, 0), self.n - 1))
        self._pos0 = float(self.position)
        self._t0 = self.now()

    def toggle(self) -> None:
        if self.playing:
            self.due()
            self.playing = False
        else:
            if not self.loop and self.position >= self.n - 1:
                self.position = 0
            self.playing = True
        self.seek(self.position)

    def step(self, delta: int) -> None:
        self.playing = False
        p = self.position + int(delta)
        self.seek(p % self.n if self.loop else p)

    def set_speed(self, speed: float) -> None:
        self.due()
        self.speed = float(min(max(speed, 1 / 64), 64))
        self.seek(self.position)


class Player:
    """A window over a scene with play/pause, stepping, a timeline slider, speed and loop.

    Parameters
    ----------
    scene : viewer.scene.Scene
        Made with ``off_screen=False``.
    frames : int array, optional
        Timeline frames to play (all by default).
    speed : float
    loop : bool
    start : int
        First timeline frame shown.
    """

    def __init__(self, scene, *, frames=None, speed: float = 1.0, loop: bool = True, start: int = 0):
        self.scene = scene
        self.frames = np.arange(scene.n_frames) if frames is None else np.asarray(frames, dtype=int)
        self.clock = Clock(len(self.frames), scene.fps, speed=speed, loop=loop)
        pos = int(np.searchsorted(self.frames, start)) if start else 0
        self.clock.seek(min(pos, len(self.frames) - 1))
        self.shown = 0
        self.dropped = 0
        self._last = -1
        self._slider = None
        self._status = None
        self._updating_slider = False
        self._autoplay = True

    # -- drawing ---------------------------------------------------------------------
    def _status_text(self) -> str:
        c = self.clock
        state = "playing" if c.playing else "paused"
        return f"{state}  x{c.speed:g}  {'loop' if c.loop else 'once'}  dropped {self.dropped}"

    def show_position(self, pos: int, *, render: bool = True) -> None:
        if pos == self._last:
            return
        if self.clock.playing and self._last >= 0:
            gap = (pos - self._last) % len(self.frames)
            self.dropped += max(gap - 1, 0)
        self._last = pos
        self.scene.set_frame(int(self.frames[pos]))
        if self._slider is not None:
            self._updating_slider = True
            self._slider.GetRepresentation().SetValue(pos)
            self._updating_slider = False
        if self._status is not None:
            self._status.SetInput(self._status_text())
        self.shown += 1
        if render:
            self.scene.plotter.render()

    def tick(self, *_):
        if self._autoplay:  # start the clock with the event loop, not before the window opened
            self._autoplay = False
            self.clock.toggle()
        self.show_position(self.clock.due())

    # -- controls -------------------------------------------------------------------
    def _key(self, fn):
        def handler():
            fn()
            self._last = -1
            self.show_position(self.clock.position)

        return handler

    def run(self) -> None:
        """Open the window and play until it is closed."""
        pl = self.scene.plotter
        pl.subplot(0, 0)
        n = len(self.frames)
        c = self.clock
        if n > 1:
            def on_slide(value):
                if not self._updating_slider:
                    c.seek(int(round(value)))
                    self._last = -1
                    self.show_position(c.position)

            self._slider = pl.add_slider_widget(
                on_slide, rng=[0, n - 1], value=c.position, title="", pointa=(0.04, 0.14), pointb=(0.96, 0.14),
                style="modern", fmt="%.0f", interaction_event="always",
            )
        self._status = add_label(pl, self._status_text(), "upper_right", font_size=max(10, self.scene.window_size[1] // 50))
        keys = {
            "space": c.toggle,
            "Right": lambda: c.step(1),
            "Left": lambda: c.step(-1),
            "Up": lambda: c.set_speed(c.speed * 2),
            "Down": lambda: c.set_speed(c.speed / 2),
            "Home": lambda: (setattr(c, "playing", False), c.seek(0)),
            "End": lambda: (setattr(c, "playing", False), c.seek(n - 1)),
            "l": lambda: setattr(c, "loop", not c.loop),
        }
        for key, fn in keys.items():
            pl.add_key_event(key, self._key(fn))
        pl.add_key_event("r", lambda: (pl.reset_camera(), pl.render()))
        self.show_position(c.position, render=False)
        pl.show(auto_close=False, interactive_update=True)
        iren = pl.iren.interactor
        iren.AddObserver("TimerEvent", self.tick)
        iren.CreateRepeatingTimer(max(1, int(500 / (self.scene.fps * max(c.speed, 1.0)))))
        pl.iren.start()
