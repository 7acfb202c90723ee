"""``lipcap export``: a mesh sequence out to OBJ, PC2, glTF 2.0 or USD, with its phones beside it."""

from __future__ import annotations

import argparse
import json
import math
import tokenize
from pathlib import Path

import numpy as np

from lipcap.argtypes import positive_number, whole_number
from lipcap.atomic import atomic_dir, check_file_replaceable, record_file, save_json
from lipcap.cli_errors import as_command_line
from lipcap.errors import LipcapError, UsageError

__all__ = ["register", "export_sequence", "FORMATS"]

FORMATS = ("obj", "pc2", "gltf", "usd")
SUFFIXES = {".glb": "gltf", ".pc2": "pc2", ".usd": "usd", ".usda": "usd", ".usdc": "usd"}
#: Units and up axis of each format unless --units/--up say otherwise: glTF 2.0 is metres with y up;
#: OBJ and USD follow it (Blender's OBJ importer and USD's upAxis turn y up into z up); a PC2 cache
#: is loaded without conversion by Blender's Mesh Cache modifier and 3ds Max, which are z up.
FPS_RANGE = (1e-3, 1e5)
DEFAULTS = {"obj": ("m", "y"), "pc2": ("m", "z"), "gltf": ("m", "y"), "usd": ("m", "y")}

EPILOG = """\
formats (from the --format, or from OUT's suffix):
  obj    OUT/ a folder: frame_000000.obj ... and phones.json
  pc2    OUT.pc2 point cache + OUT.obj (frame 0, the mesh it drives) + OUT.pc2.phones.json
  gltf   OUT.glb: mean shape + PCA morph targets with animated weights (metres, y up) + OUT.glb.phones.json
  usd    OUT.usd / .usdc / .usda: a mesh with time-sampled points + OUT.usd.phones.json

examples:
  lipcap export talker/ -o talker.glb                 glTF for Blender, Unreal, three.js
  lipcap export synth/ -o synth.pc2                   Blender Mesh Cache / 3ds Max (z up)
  lipcap export talker/ -o talker.usda --units cm     USD in centimetres (Maya)
  lipcap export talker/ --format obj -o talker_obj/   one OBJ per frame
"""


_positive = positive_number
_count = whole_number(1)


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="export a mesh sequence to OBJ, PC2, glTF 2.0 (.glb) or USD for Blender, Maya, Unreal",
        description="Export a registered, generated or synthesised mesh sequence as an OBJ sequence, a PC2 point "
        "cache, a glTF 2.0 binary with morph-target animation, or a USD mesh with time-sampled points; the phone "
        "labels go beside it as JSON with absolute times. See docs/export.md.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sequence", metavar="SEQ", help="a mesh-sequence folder")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="the file (or, for obj, the folder) to write")
    p.add_argument("--format", choices=FORMATS, help="the format (default: from OUT's suffix: .glb .pc2 .usd .usda .usdc)")
    p.add_argument("--units", choices=("m", "cm", "mm"), help="exported length unit (default m; glTF is always m)")
    p.add_argument("--up", choices=("y", "z"), help="exported up axis (default y, z for pc2; glTF is always y)")
    p.add_argument("--fps", type=_positive, metavar="F", help="frame rate written to the file (default: the sequence's); frames are not resampled")
    p.add_argument("--morph", choices=("pca", "frames"), default="pca",
                   help="glTF morph targets: a PCA basis of the sequence (default) or one target per frame")
    p.add_argument("--max-targets", type=_count, default=256, metavar="K",
                   help="glTF: the most PCA morph targets to use to reach 0.01 mm (default 256)")
    p.add_argument("--tolerance", type=_positive, default=0.01, metavar="MM",
                   help="glTF: the largest vertex error the PCA basis may leave, in mm (default 0.01)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing output files (an OBJ folder: only lipcap's files in it)")
    p.add_argument("--json", action="store_true", help="print a summary as one JSON object")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success (except --json)")
    p.set_defaults(func=_export)


def _format_of(out: Path, fmt: str | None) -> str:
    if fmt is None:
        fmt = SUFFIXES.get(out.suffix.lower())
        if fmt is None:
            raise LipcapError(f"{out}: cannot tell the format from the name; give --format obj|pc2|gltf|usd "
                              f"(or name it .glb, .pc2, .usd, .usda, .usdc)")
    want = {"gltf": (".glb",), "pc2": (".pc2",), "usd": (".usd", ".usda", ".usdc")}.get(fmt)
    if want and out.suffix.lower() not in want:
        raise LipcapError(f"{out}: a {fmt} export is named {' or '.join(want)}")
    if fmt == "obj" and out.suffix.lower() in (".obj", *SUFFIXES):
        raise LipcapError(f"{out}: an obj export is a folder of OBJ files; give a folder name without {out.suffix}")
    return fmt


def _sidecar(out: Path) -> Path:
    """``OUT.phones.json`` beside a single-file export (``talk.glb`` -> ``talk.glb.phones.json``)."""
    return out.with_name(out.name + ".phones.json")


def _files_of(out: Path, fmt: str) -> list[Path]:
    """The single files a format writes (an OBJ sequence is a folder instead)."""
    side = _sidecar(out)
    return {"pc2": [out, out.with_suffix(".obj"), side], "gltf": [out, side], "usd": [out, side]}[fmt]


def _check_files(files, overwrite: bool) -> None:
    """Each file lipcap would write: absent, or an earlier export of lipcap's (unless ``overwrite``)."""
    for f in files:
        if f.is_dir() and not f.is_symlink():
            raise LipcapError(f"{f}: is a folder; refusing to replace it with a file (choose another output name)")
        check_file_replaceable(f, overwrite=overwrite)


#: What reading a damaged sequence can raise besides LipcapError (a header numpy cannot tokenise,
#: a meta.json that is not an object, a value of the wrong type)
_READ_ERRORS = (ValueError, TypeError, AttributeError, KeyError, IndexError, OverflowError, SyntaxError,
                tokenize.TokenError)


def _open_sequence(path: Path):
    """The :class:`~lipcap.meshseq.MeshSequence` at ``path``; any damage is a one-line error naming it."""
    from lipcap.meshseq import MeshSequence  # lazy: the sequence reader and its label readers, kept off `lipcap --help`

    try:
        return MeshSequence(path)
    except LipcapError:
        raise
    except _READ_ERRORS as e:
        raise LipcapError(f"{path}: not a readable mesh sequence ({type(e).__name__}: {e}); "
                          f"check its meta.json, sentences.json and .npy files") from None


def export_sequence(seq_path, out, *, fmt: str | None = None, units: str | None = None, up: str | None = None,
                    fps: float | None = None, morph: str = "pca", max_targets: int = 256,
                    tolerance_mm: float = 0.01, overwrite: bool = False) -> dict:
    """Export the mesh sequence at ``seq_path`` to ``out``; the summary :program:`lipcap export --json` prints.

    Parameters
    ----------
    seq_path : path-like
        A mesh-sequence folder.
    out : path-like
        The output file, or folder for ``"obj"``.
    fmt : {"obj", "pc2", "gltf", "usd"}, optional
        From ``out``'s suffix by default.
    units, up : str, optional
        See :data:`DEFAULTS`; glTF accepts only metres and y up.
    fps : float, optional
        The sequence's frame rate by default.
    morph : {"pca", "frames"}
        glTF morph targets.
    max_targets : int
        glTF: the cap on PCA morph targets.
    tolerance_mm : float
        glTF: the largest vertex error the PCA basis may leave.
    overwrite : bool
        Replace existing output files; an OBJ folder is replaced as
        :func:`lipcap.atomic.atomic_dir` allows.

    Returns
    -------
    dict
        ``format``, ``output``, ``files``, ``bytes``, ``frames``, ``vertices``,
        ``faces``, ``fps``, ``units``, ``up``, ``phones`` and
        ``max_error_mm`` (largest vertex distance, after undoing units and
        axes, between what the files hold and the sequence); for glTF also
        ``morph`` and ``morph_targets``.

    Raises
    ------
    LipcapError
        For a missing or broken sequence, an unknown format, or an output
        that may not be replaced; in the words of :program:`lipcap export`'s flags.
    """
    with as_command_line(_FLAGS):
        return _export_sequence(seq_path, out, fmt=fmt, units=units, up=up, fps=fps, morph=morph,
                                max_targets=max_targets, tolerance_mm=tolerance_mm, overwrite=overwrite)


#: parameters of :mod:`lipcap.export` and :mod:`lipcap.atomic` that :func:`export_sequence`'s flags set
_FLAGS = {"tol_mm": "--tolerance", "tolerance_mm": "--tolerance", "max_targets": "--max-targets", "fps": "--fps",
          "overwrite": "--overwrite"}


def _export_sequence(seq_path, out, *, fmt, units, up, fps, morph, max_targets, tolerance_mm, overwrite) -> dict:
    from lipcap import export as ex  # lazy: the writers (and their imports), kept off `lipcap --help`

    out = Path(out)
    if fmt is not None and fmt not in FORMATS:
        raise LipcapError(f"format {fmt!r}: expected one of {', '.join(FORMATS)}")
    fmt = _format_of(out, fmt)
    d_units, d_up = DEFAULTS[fmt]
    if fmt == "gltf" and (units not in (None, "m") or up not in (None, "y")):
        raise LipcapError("glTF 2.0 is metres with y up (its specification); --units and --up cannot change that")
    units, up = units or d_units, up or d_up
    seq_path = Path(seq_path)
    seq = _open_sequence(seq_path)
    if out.resolve() == seq_path.resolve() or seq_path.resolve() in out.resolve().parents:
        raise LipcapError(f"{out}: is inside the sequence folder {seq_path}; write the export elsewhere")
    if seq.n_frames == 0 or seq.n_vertices == 0:
        raise LipcapError(f"{seq_path}: holds {seq.n_frames} frames of {seq.n_vertices} vertices; nothing to export")
    where = "--fps" if fps else f"{seq_path / 'meta.json'}: fps"
    fps = float(fps or seq.fps)
    if not (math.isfinite(fps) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        # beyond these, float32 key times overflow or stop increasing
        error = UsageError if where == "--fps" else LipcapError  # a bad option, or a bad file
        raise error(f"{where} {fps!r} is not a frame rate from {FPS_RANGE[0]:g} to {FPS_RANGE[1]:g}"
                    + ("" if where == "--fps" else "; give --fps"))
    vertices = np.asarray(seq.vertices, dtype=np.float32)
    bad = ~np.isfinite(vertices).all(axis=(1, 2))
    if bad.any():
        raise LipcapError(f"{seq_path / 'vertices.npy'}: frame {int(np.argmax(bad))} holds NaN or infinite coordinates")
    faces = seq.faces
    if fmt != "obj":
        _check_files(_files_of(out, fmt), overwrite)
    phones = ex.phones_sidecar(seq, fps)
    name = seq_path.resolve().name or "lipcap"
    summary = {"format": fmt, "sequence": str(seq_path), "output": str(out), "frames": seq.n_frames,
               "vertices": seq.n_vertices, "faces": int(faces.shape[0]), "fps": fps, "units": units, "up": up}
    header = f"lipcap export of {name}: {units}, {up} up, {fps:g} fps"
    if fmt == "gltf":
        if morph == "frames":
            basis = ex.frame_morph_basis(vertices, units, up)
        else:
            basis = ex.pca_morph_basis(vertices, units, up, max_targets=max_targets, tol_mm=tolerance_mm)
        files = [ex.write_glb(out, basis, faces, fps=fps, name=name, extras={"lipcap": {"source": str(seq_path)}})]
        summary.update(morph=basis.kind, morph_targets=int(basis.targets.shape[0]), max_error_mm=basis.max_error_mm)
    else:
        points = ex.to_units(vertices, units, up).astype(np.float32)
        summary["max_error_mm"] = float(np.linalg.norm(ex.from_units(points, units, up) - vertices, axis=-1).max())
        if fmt == "obj":
            with atomic_dir(out, artefact="obj sequence", overwrite=overwrite) as tmp:
                written = ex.write_obj_sequence(tmp, points, faces, header=header)
                save_json(tmp / "phones.json", phones)
            files = [out / p.name for p in written] + [out / "phones.json"]
        elif fmt == "pc2":
            files = [ex.write_pc2(out, points), ex.write_obj(out.with_suffix(".obj"), points[0], faces, header=header)]
        else:
            files = [ex.write_usd(out, points, faces, fps=fps, units=units, up=up, name=name,
                                  custom={"lipcapSource": str(seq_path)})]
    if fmt != "obj":
        side = _sidecar(out)
        save_json(side, phones)
        files.append(side)
        for f in files:  # so that a rerun may replace them
            record_file(f)
    summary.update(files=[str(f) for f in files], bytes=sum(f.stat().st_size for f in files),
                   phones=str(out / "phones.json" if fmt == "obj" else _sidecar(out)))
    return summary


def _export(args) -> int:
    summary = export_sequence(args.sequence, args.output, fmt=args.format, units=args.units, up=args.up, fps=args.fps,
                              morph=args.morph, max_targets=args.max_targets,
                              tolerance_mm=args.tolerance, overwrite=args.overwrite)
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        extra = f", {summary['morph_targets']} morph targets" if "morph_targets" in summary else ""
        print(f"lipcap export: {summary['output']}: {summary['format']}, {summary['frames']} frames x "
              f"{summary['vertices']} vertices{extra}, {len(summary['files'])} files, {summary['bytes']} bytes, "
              f"max error {summary['max_error_mm']:.2g} mm")
    return 0
