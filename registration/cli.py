"""``lipcap register``, ``lipcap template`` and ``lipcap bench register``."""

from __future__ import annotations


def register(sub) -> None:
    from lipcap.options import add_options
    from registration import take
    from registration.options import TemplateOptions

    take.register(sub)
    p = sub.add_parser("template", help="wrap the base face onto a take's surface at a neutral frame: the registration template",
                       description="Write a registration template (mesh + marker layout) from a take's own data: the base "
                                   "mesh (the shipped generic face, or --base) is aligned to the reconstructed surface of "
                                   "frame N (TAKE/surfaces/), fitted to it non-rigidly, and the painted markers seen in "
                                   "frame N's colour images are placed on it. Needs lipcap reconstruct first; never reads "
                                   "TAKE/truth/.")
    p.add_argument("take", help="take folder with rig.yaml, images/ and surfaces/")
    p.add_argument("--frame", type=int, default=0, metavar="N",
                   help="a neutral frame (lips closed, markers seen) to wrap the base onto (default 0)")
    p.add_argument("--base", metavar="MESH",
                   help="base mesh (PLY or OBJ, face frame, mm) with a JSON sidecar MESH.json of vertex groups "
                        "(default: the shipped generic face)")
    p.add_argument("--rig", metavar="RIG.yaml", help="the calibration (default TAKE/rig.yaml)")
    p.add_argument("--pattern", metavar="NAME", help="colour frame file names, e.g. 'cam_{frame:04d}.png'")
    p.add_argument("--min-markers", dest="min_markers_flag", type=int, default=None, metavar="K",
                   help="fewest point markers frame N must show, the option min_markers (default 12, at least 3)")
    p.add_argument("--max-lip-gap", dest="max_lip_gap_flag", type=float, default=None, metavar="MM",
                   help="largest opening of the lips at the midline at frame N, the option max_lip_gap_mm (default 5 mm; the lips at rest show 3 to 4 mm at 640x512)")
    p.add_argument("--neutral-frames", dest="neutral_frames_flag", type=int, default=None, metavar="K",
                   help="average the wraps of frame N and of the neutral frames among the next K-1, the option "
                        "neutral_frames (default 6; 1: frame N alone)")
    p.add_argument("--scale", action="store_true",
                   help="also fit the base's scale (a base mesh of another size than the subject), the option fit_scale")
    p.add_argument("-o", "--output", "--out", dest="out", required=True, help="the template folder to write")
    p.add_argument("--json", action="store_true", help="print one JSON object (the template folder, vertices, markers)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a folder lipcap cannot prove it wrote; only lipcap's own files there are replaced, none other is deleted")
    add_options(p, TemplateOptions)

    def run(a):
        from pathlib import Path

        from lipcap.atomic import check_replaceable
        from lipcap.errors import LipcapError, UsageError
        from lipcap.options import options_from_args
        from lipcap.outdir import check_output_folder
        from registration.layout import ARTEFACT, read_template
        from registration.wrap import wrap_template

        if a.frame < 0:
            raise UsageError(f"--frame must be a frame number >= 0, not {a.frame}")
        # the flags' dests differ from the options' names: an error naming an option is not reworded as its flag
        shorthands = {"min_markers": a.min_markers_flag, "max_lip_gap_mm": a.max_lip_gap_flag, "fit_scale": True if a.scale else None,
                      "neutral_frames": a.neutral_frames_flag}
        opts = options_from_args(a, TemplateOptions, values={k: v for k, v in shorthands.items() if v is not None})
        check_output_folder(a.out, "the template")  # before reading the take, not after it
        check_replaceable(a.out, ARTEFACT, overwrite=a.overwrite)
        if not Path(a.take).is_dir():
            raise LipcapError(f"{a.take}: take folder not found")
        out = wrap_template(a.take, a.out, frame=a.frame, base=a.base, rig=a.rig, pattern=a.pattern, options=opts,
                            overwrite=a.overwrite)
        t = read_template(out)
        from lipcap.atomic import load_json

        fit = load_json(Path(out) / "template.json")["fit"]
        used, left = fit["neutral_frames_used"], sorted(fit["neutral_frames_left_out"], key=int)
        if a.json:
            import json

            print(json.dumps({"out": str(out), "vertices": int(len(t.vertices)), "markers": int(len(t.ids)),
                              "point_markers": int(len(t.points)), "frame": a.frame, "frames_averaged": used,
                              "frames_left_out": [int(f) for f in left]}))
        else:
            frames = f"frame {used[0]}" if len(used) == 1 else f"frames {', '.join(map(str, used))} averaged"
            if left:
                frames += f" (frames {', '.join(left)} left out: see template.json fit.neutral_frames_left_out)"
            print(f"wrote {out} from {frames}: {len(t.points)} point markers and {len(t.contour)} lip contour "
                  "samples placed")
        return 0

    p.set_defaults(func=run)


def register_bench(bench_sub) -> None:
    from registration import bench

    bench.register_bench(bench_sub)
