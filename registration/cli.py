"""``lipcap register`` and ``lipcap bench register``."""

from __future__ import annotations


def register(sub) -> None:
    from registration import take

    take.register(sub)
    p = sub.add_parser("template", help="write a registration template (mesh + marker layout) for a rendered take",
                       description="Write the template folder of a rendered take: the neutral face of the synthetic "
                                   "talker and the marker layout painted on it (from TAKE/truth/markers.json).")
    p.add_argument("take")
    p.add_argument("-o", "--output", "--out", dest="out", required=True, help="the template folder to write")
    p.add_argument("--json", action="store_true", help="print one JSON object (the template folder, vertices, markers)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a folder lipcap cannot prove it wrote; only lipcap's own files there are replaced, none other is deleted")

    def run(a):
        from lipcap.atomic import check_replaceable
        from lipcap.outdir import check_output_folder
        from registration.bench import template_for_take
        from registration.layout import ARTEFACT, check_take_template

        check_output_folder(a.out, "the template")  # before reading the take, not after it
        check_replaceable(a.out, ARTEFACT, overwrite=a.overwrite)
        check_take_template(a.take)
        out = template_for_take(a.take, a.out, overwrite=a.overwrite)
        if a.json:
            import json

            from registration.layout import read_template

            t = read_template(out)
            print(json.dumps({"out": str(out), "vertices": int(len(t.vertices)), "markers": int(len(t.ids))}))
        else:
            print(f"wrote {out}")
        return 0

    p.set_defaults(func=run)


def register_bench(bench_sub) -> None:
    from registration import bench

    bench.register_bench(bench_sub)
