"""The interactive player in a real window (under xvfb-run where it is installed): keys, stepping, real-time playback."""

import json
import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from lipcap.meshseq import write_mesh_sequence
from viewer.bench import talking_cap

SCRIPT = textwrap.dedent(
    """
    import json, sys, time
    from viewer.player import Player
    from viewer.scene import Scene
    from viewer.timeline import open_sequences

    sc = Scene(open_sequences([sys.argv[1], sys.argv[1]]), window_size=(160, 120), off_screen=False)
    pl = Player(sc)
    iren = sc.plotter.iren.interactor
    out = {}
    t0 = [None]

    def press(key):
        iren.SetKeySym(key)
        iren.InvokeEvent("KeyPressEvent")

    def script(obj, ev):
        now = time.perf_counter()
        if t0[0] is None:
            t0[0] = now
        if "played" not in out and now - t0[0] > 1.0:
            out["played"] = pl.clock.due()  # the position due now, by the wall clock
            out["elapsed"] = time.perf_counter() - t0[0]
            out["shown_frames"] = pl.shown
            press("space")
            out["paused"] = not pl.clock.playing
            press("Home")
            out["home"] = sc.frame
            for _ in range(3):
                press("Right")
            out["after_right"] = sc.frame
            press("Left")
            out["after_left"] = sc.frame
            press("Up")
            out["speed"] = pl.clock.speed
            out["left_panel"] = sc._shown[0]
            out["right_panel"] = sc._shown[1]
            iren.TerminateApp()

    iren.AddObserver("TimerEvent", script)
    pl.run()
    print(json.dumps(out))
    sc.close()
    """
)


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="needs xvfb-run for a window without a screen")
def test_player_keys_step_frames_and_playback_keeps_real_time(tmp_path):
    v, f, g, _ = talking_cap(600, n_vertices=2000)
    p = write_mesh_sequence(tmp_path / "s", v, f, {k: x[x < 2000] for k, x in g.items()})
    # a fresh user's environment: no offscreen window choice inherited from this test process
    env = {k: v for k, v in os.environ.items() if k != "VTK_DEFAULT_OPENGL_WINDOW"}
    for _ in range(3):
        r = subprocess.run(
            ["xvfb-run", "-a", sys.executable, "-c", SCRIPT, str(p)], capture_output=True, text=True, timeout=120, env=env
        )
        # on a loaded machine the virtual X server is sometimes not up when the window opens: the
        # environment's failure, not the player's, so the run is tried again
        if "bad X server connection" not in r.stderr and "without X display" not in r.stderr:
            break
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert "played" in out, (r.stdout[-1000:], r.stderr[-2000:])
    # after about a second at 60 Hz the clock is about 60 frames in, however slow the renders (frames are dropped)
    assert abs(out["played"] - 60 * out["elapsed"]) <= 3, out
    assert 1 <= out["shown_frames"] <= out["played"] + 1, out  # one render per shown frame, never more than due
    assert out["paused"] and out["home"] == 0
    assert out["after_right"] == 3 and out["after_left"] == 2
    assert out["speed"] == 2.0
    assert out["left_panel"] == out["right_panel"] == 2
