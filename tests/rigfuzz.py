"""Fuzzing ``read_rig``: mutated and random rig files, read in a child process.

Each batch of inputs is read by one child process that prints one outcome
line per file, so a hang or a native abort of the reader ends that child,
not the caller, and the last line printed points at the input that did it.

Used by ``tests/test_rigfile_safety.py``; run on its own for a long fuzz::

    PYTHONPATH=$PWD python tests/rigfuzz.py --n 20000 --seed 1
"""

from __future__ import annotations

import argparse
import collections
import os
import random
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

#: The child: reads each path given on stdin with ``module:function`` and
#: prints ``rig``, ``error`` (a one-line LipcapError naming the file),
#: ``unnamed MESSAGE`` (a LipcapError that does not) or ``other TYPE: MESSAGE``.
DRIVER = r"""
import importlib, sys
from lipcap.errors import LipcapError
mod, fn = sys.argv[1].split(":")
read = getattr(importlib.import_module(mod), fn)
for line in sys.stdin:
    p = line.rstrip("\n")
    try:
        read(p)
        out = "rig"
    except LipcapError as e:
        msg = str(e)
        out = "error" if p in msg and "\n" not in msg else "unnamed " + msg
    except BaseException as e:
        out = "other " + type(e).__name__ + ": " + " ".join(str(e).split())[:200]
    print(out, flush=True)
"""


@dataclass
class Batch:
    """What a child made of a batch: one outcome per input it finished."""

    outcomes: list[str]
    crashed: str = ""  # "", "hang" or "exit N" where the child did not finish the batch
    stderr: str = ""

    @property
    def culprit(self) -> int | None:
        """Index of the input the child was reading when it hung or died."""
        return len(self.outcomes) if self.crashed else None


def run_batch(paths, *, timeout: float = 60.0, reader: str = "lipcap.rigfile:read_rig",
              extra_path: str | None = None) -> Batch:
    """Read ``paths`` with ``reader`` in one child process limited to ``timeout`` seconds."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (extra_path, str(REPO), env.get("PYTHONPATH")) if p)
    stdin = "".join(f"{p}\n" for p in paths)
    try:
        r = subprocess.run([sys.executable, "-c", DRIVER, reader], input=stdin, capture_output=True,
                           text=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        return Batch(out.splitlines(), "hang")
    outcomes = r.stdout.splitlines()
    crashed = "" if r.returncode == 0 and len(outcomes) == len(paths) else f"exit {r.returncode}"
    return Batch(outcomes, crashed, r.stderr[-2000:])


# --- inputs -----------------------------------------------------------------

class RandomPick:
    """Choices from ``random.Random`` (the standalone fuzz)."""

    def __init__(self, rng: random.Random):
        self.rng = rng

    def int(self, lo: int, hi: int) -> int:
        return self.rng.randint(lo, hi)

    def choice(self, seq):
        return seq[self.rng.randrange(len(seq))]

    def bytes(self, n: int) -> bytes:
        return self.rng.randbytes(n)


TOKENS = [
    "", " ", "\n", "\t", "0", "1", "-1", "3", "1.5", "-1500.", "1e309", "1e-300", "99999999999999999999",
    "9" * 400, "-" + "9" * 400, "1e308", "-1.7e308", "1e10",
    ".Nan", ".Inf", "-.Inf", "nan", "inf", "yes", "null", "~", "[", "]", "{", "}", ",", ":", ": ", "- ",
    "? ", "&a", "*a", "!!opencv-matrix", "!opencv-matrix", "!!python/object:os.system", "!!binary",
    "!!timestamp", "!!int", "!!float", "!!str", "|", ">", "---", "...", "%YAML:1.0", "%YAML 1.2", "%TAG",
    '"', "'", "#", "\\", "cameras", "pairs", "cam0", "cam1", "cam9", "K", "R", "t", "dist", "size",
    "kind", "ir", "colour", "rows", "cols", "dt", "data", "d", "f", "u", "3d", "x", "0d", "600d",
    "\u00e9", "\u200b", "\ufeff", "\U0001f600", "\x00", "\x85", "\u2028",
]


def mutate(text: bytes, pick, n_ops: int | None = None) -> bytes:
    """``text`` after one to three random edits: lines deleted, duplicated,
    swapped or re-indented, a cut at a byte, a token replaced, bytes or
    characters inserted."""
    for _ in range(n_ops if n_ops is not None else pick.int(1, 3)):
        lines = text.split(b"\n")
        op = pick.int(0, 7)
        i = pick.int(0, max(len(lines) - 1, 0))
        if op == 0:  # delete a line
            del lines[i:i + 1]
        elif op == 1:  # duplicate a line
            lines[i:i + 1] = lines[i:i + 1] * 2
        elif op == 2:  # swap two lines
            j = pick.int(0, max(len(lines) - 1, 0))
            if lines:
                lines[i], lines[j] = lines[j], lines[i]
        elif op == 3:  # re-indent a line
            if lines:
                lines[i] = b" " * pick.int(0, 8) + lines[i].lstrip(b" ")
        elif op == 4:  # cut the file at a byte
            return text[:pick.int(0, len(text))]
        elif op == 5:  # replace a token
            words = text.split(b" ")
            k = pick.int(0, max(len(words) - 1, 0))
            if words:
                words[k] = pick.choice(TOKENS).encode("utf-8")
            text = b" ".join(words)
            continue
        elif op == 6:  # insert random bytes
            k = pick.int(0, len(text))
            text = text[:k] + pick.bytes(pick.int(1, 8)) + text[k:]
            continue
        else:  # insert random characters (a surrogate makes invalid UTF-8)
            k = pick.int(0, len(text))
            s = "".join(chr(pick.int(0, 0x10FFFF)) for _ in range(pick.int(1, 4)))
            text = text[:k] + s.encode("utf-8", "surrogatepass") + text[k:]
            continue
        text = b"\n".join(lines)
    return text


def yamlish(pick) -> bytes:
    """Random text of YAML tokens, indentation and rig words."""
    parts = []
    for _ in range(pick.int(0, 60)):
        r = pick.int(0, 9)
        if r == 0:
            parts.append("\n" + " " * pick.int(0, 6))
        elif r == 1:
            parts.append(str(pick.int(-5, 2000)))
        else:
            parts.append(pick.choice(TOKENS))
    return "".join(parts).encode("utf-8", "surrogatepass")


_ROTATIONS = [
    ["1.", "0.", "0.", "0.", "1.", "0.", "0.", "0.", "1."],
    ["0", "-1", "0", "1", "0", "0", "0", "0", "1"],
    ["0.99146077487998974", "-0.12803794780410824", "-0.024734910480587898", "0.12737454623710029",
     "0.99149359845177454", "-0.026761337785020073", "0.027950972170267135", "0.02338221869848095",
     "0.99933578691222369"],
]


def rig_like(pick) -> bytes:
    """A rig file in the right layout whose fields are each wrong now and then:
    shapes, dt, counts, values (NaN, negative focal lengths, a non-rotation),
    sizes, kinds, names."""
    def bad():  # rare enough that about a third of the files are valid
        return pick.int(0, 29) == 0

    def num():
        return pick.choice(["0.", "1.", "-1.", "1500.", ".Nan", "-.Inf", "1e-300", "0.5", str(pick.int(-3, 3)),
                            "9" * 400, "1e308"])

    names = [f"cam{i}" for i in range(pick.int(0 if bad() else 1, 3))]
    listed = names + (["ghost"] if bad() else [])
    out = [pick.choice(["%YAML:1.0\n---\n", "%YAML 1.2\n---\n", "---\n", ""])]
    out.append("cameras: [ " + ", ".join(listed) + " ]\n")
    for n in names:
        out.append(f"{n}:\n")
        f = pick.choice(["1500.", "800.5", "1.e+03"])
        good = {
            "K": (3, 3, [f, "0.", "640.", "0.", f, "512.", "0.", "0.", "1."]),
            "dist": (1, 5, [pick.choice(["0.", "-0.1", "1e-05", "0.02"]) for _ in range(5)]),
            "R": (3, 3, pick.choice(_ROTATIONS)),
            "t": (3, 1, [str(pick.int(-300, 300)) + ".", "0.", "1.5"]),
        }
        for key, (rows, cols, data) in good.items():
            dt = pick.choice(["d", "f"])
            if bad():
                rows, cols = pick.int(0, 4), pick.int(0, 14)
            if bad():
                dt = pick.choice(["u", "3d", "q", "", "1.5", "600d"])
            if bad():
                data = [num() for _ in range(pick.int(0, 16))]
            elif bad():
                data = list(data)
                data[pick.int(0, len(data) - 1)] = num()
            out.append(f"   {key}: !!opencv-matrix\n      rows: {rows}\n      cols: {cols}\n      dt: {dt}\n")
            out.append("      data: [ " + ", ".join(data) + " ]\n")
        w, h = (pick.choice([pick.int(-2, 70000), "9" * 400, "1e308"]), pick.int(-2, 70000)) if bad() \
            else (1280, 1024)
        out.append(f"   size: [ {w}, {h} ]\n")
        out.append(f"   kind: {pick.choice(['rgb', '1', '']) if bad() else pick.choice(['ir', 'colour'])}\n")
    if pick.int(0, 3):
        pairs = listed[:2] if len(listed) >= 2 and not bad() else \
            [pick.choice(listed + ["nobody"]) for _ in range(pick.int(0, 4))]
        out.append("pairs: [ " + ", ".join(pairs) + " ]\n")
    return "".join(out).encode("utf-8")


def base_rigs() -> list[bytes]:
    """Valid rig files: as ``write_rig`` writes them, with OpenCV 4's header, and in flow style."""
    import cv2

    from lipcap.rigfile import Camera, Rig, write_rig

    rng = np.random.default_rng(0)
    rig = Rig()
    for i, kind in enumerate(["ir", "colour"]):
        R, _ = cv2.Rodrigues(rng.normal(size=3) * 0.2)
        rig.cameras[f"cam{i}"] = Camera(f"cam{i}", [[1500, 0, 640.3], [0, 1501, 500.7], [0, 0, 1]],
                                        rng.normal(size=5) * 0.01, R, rng.normal(size=3) * 100, (1280, 1024), kind)
    rig.pairs = [("cam0", "cam1")]
    with tempfile.TemporaryDirectory() as d:
        write_rig(Path(d) / "rig.yaml", rig)
        written = (Path(d) / "rig.yaml").read_bytes()
    header, _, body = written.partition(b"\n")
    nodes = body[body.index(b"cam0:\n"):body.index(b"pairs:")]
    flow = b"%YAML:1.0\n---\ncameras: [ cam0, cam1 ]\n" + nodes + b"pairs: [ cam0, cam1 ]\n"
    return [written, b"%YAML:1.0\n" + body, flow]


# --- the standalone fuzz ----------------------------------------------------

@dataclass
class Tally:
    counts: collections.Counter = field(default_factory=collections.Counter)
    bad: list[tuple[str, bytes]] = field(default_factory=list)  # (outcome, input) other than rig / error


def fuzz(inputs: list[bytes], workdir: Path, *, batch: int = 500, timeout: float = 120.0, **kw) -> Tally:
    """Read every input in child processes; a hang or abort skips to the next input."""
    paths = []
    for i, data in enumerate(inputs):
        p = workdir / f"in{i:06d}" / "rig.yaml"
        p.parent.mkdir()
        p.write_bytes(data)
        paths.append(p)
    tally = Tally()
    start = 0
    while start < len(paths):
        chunk = paths[start:start + batch]
        b = run_batch(chunk, timeout=timeout, **kw)
        for k, out in enumerate(b.outcomes):
            tally.counts[out.split(" ")[0]] += 1
            if out not in ("rig", "error"):
                tally.bad.append((out, inputs[start + k]))
        if b.crashed:
            tally.counts[b.crashed.split(" ")[0]] += 1
            tally.bad.append((b.crashed, inputs[start + b.culprit]))
            start += b.culprit + 1
        else:
            start += len(chunk)
    return tally


def make_inputs(n: int, seed: int) -> list[bytes]:
    """``n`` inputs: half mutations of valid rig files, the rest random and rig-like text."""
    pick = RandomPick(random.Random(seed))
    bases = base_rigs()
    out = []
    for i in range(n):
        r = i % 4
        if r < 2:
            out.append(mutate(pick.choice(bases), pick))
        elif r == 2:
            out.append(yamlish(pick))
        else:
            out.append(rig_like(pick))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="number of inputs")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--batch", type=int, default=500, help="inputs per child process")
    ap.add_argument("--reader", default="lipcap.rigfile:read_rig", help="module:function to fuzz")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    inputs = make_inputs(a.n, a.seed)
    with tempfile.TemporaryDirectory() as d:
        tally = fuzz(inputs, Path(d), batch=a.batch, reader=a.reader)
    c = tally.counts
    print(f"{a.n} inputs (seed {a.seed}) in {time.perf_counter() - t0:.0f} s: {c['rig']} Rig, "
          f"{c['error']} LipcapError, {c['unnamed']} LipcapError not naming the file, "
          f"{c['other']} other exceptions, {c['hang']} hangs, {c['exit']} crashed children")
    for out, data in tally.bad[:10]:
        print(f"  {out[:160]}  <- {data[:120]!r}")
    return 1 if tally.bad else 0


if __name__ == "__main__":
    sys.exit(main())
