"""``lipcap manifold build|report`` and ``lipcap bench manifold``.

Every setting of ``manifold build`` is an option of
:class:`manifold.options.ManifoldOptions` (``--set KEY=VALUE``,
``--show-options``); the older flags (``--states``, ``--dims``, ...) are
shorthands for one option each (:data:`SHORTHANDS`).
"""

from __future__ import annotations

from lipcap.argtypes import whole_number
from lipcap.errors import LipcapError, UsageError
from lipcap.options import add_options, options_from_args
from manifold.options import PCA_METHODS, TASK_SPACE_METHODS, ManifoldOptions

__all__ = ["register", "register_bench", "SHORTHANDS"]

#: ``lipcap manifold build``'s shorthand flags: argparse dest -> (option path, flag).
SHORTHANDS = {
    "components": ("pca.n_components", "--components"), "pca": ("pca.method", "--pca"),
    "x_fraction": ("pca.x_fraction", "--x-fraction"), "n_x": ("pca.n_x", "--n-x"),
    "dims": ("task_space.dims", "--dims"), "method": ("task_space.method", "--method"),
    "landmarks": ("task_space.landmarks", "--landmarks"), "states": ("states.n_states", "--states"),
    "state_dims": ("states.dims", "--state-dims"), "markov_states": ("markov.n_states", "--markov-states"),
    "markov_state_dims": ("markov.dims", "--markov-state-dims"), "tangent_dims": ("phases.dims", "--tangent-dims"),
    "neighbors": ("phases.neighbors", "--neighbors"), "seed": ("random_state", "--seed"),
}


_positive = whole_number(1)


def _positive_number(v):
    import argparse
    import math

    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {v!r}") from None
    if not math.isfinite(x) or x <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {v!r}")
    return x


def _markov_states(v):
    return "auto" if v == "auto" else _positive(v)


def register(sub) -> None:
    p = sub.add_parser("manifold", help="build the visual speech manifold and plot its properties",
                       description="The shape+velocity task space of registered lip motion (EM-PCA, G, PCA of D, states, tangents).")
    msub = p.add_subparsers(dest="manifold_command", metavar="MANIFOLD_COMMAND")
    p.set_defaults(func=lambda a: p.print_help() or 2)

    b = msub.add_parser("build", help="fit a manifold model on mesh sequences",
                        description="Fit the visual speech manifold on one or more registered mesh sequences of one topology "
                                    "(e.g. TAKE1/registered TAKE2/registered), each with the phone labels of its "
                                    "sentences, and save it as a self-contained folder of .npy arrays and model.json.")
    b.add_argument("sequences", nargs="+", metavar="SEQ",
                   help="mesh-sequence folders with phone labels (a take's registered/, or 'lipcap rig speech' output)")
    b.add_argument("-o", "--output", "--out", dest="out", required=True, metavar="MODEL", help="model folder to write (replaced atomically)")
    g = b.add_argument_group("shorthands", "each sets one option (the same as --set KEY=VALUE; giving both is refused)")
    g.add_argument("--components", type=_positive, help="X components computed, pca.n_components (default 100)")
    g.add_argument("--pca", choices=PCA_METHODS,
                   help="out-of-core PCA, pca.method: randomized block subspace iteration (subspace, default) or "
                        "EM-PCA (em, Roweis 1998)")
    g.add_argument("--x-fraction", type=float,
                   help="X components in G: those holding this fraction of the recovered variance, pca.x_fraction "
                        "(default 0.99)")
    g.add_argument("--n-x", type=_positive, help="X components in G, pca.n_x (overrides --x-fraction)")
    g.add_argument("--dims", type=_positive, help="task-space dimensions kept, task_space.dims (default 10)")
    g.add_argument("--method", choices=TASK_SPACE_METHODS,
                   help="task_space.method: PCA of the rows of D (pca, default, the paper's) or classical MDS of D "
                        "squared (mds)")
    g.add_argument("--landmarks", type=_positive, metavar="M",
                   help="use distances to M random training frames only, task_space.landmarks (scales past an n x n "
                        "matrix)")
    g.add_argument("--states", type=_positive, help="K-means states, states.n_states (default 200)")
    g.add_argument("--state-dims", type=_positive,
                   help="task-space dimensions for states, S, V and the zero-velocity plane, states.dims (default 3)")
    g.add_argument("--markov-states", type=_markov_states,
                   help="K-means states of the Markov model synthesis walks, markov.n_states: a number, or 'auto' "
                        "(one per 7 training frames, between --states and 4000; default)")
    g.add_argument("--markov-state-dims", type=_positive,
                   help="task-space dimensions of the Markov states, markov.dims (default 4)")
    g.add_argument("--tangent-dims", type=_positive,
                   help="task-space dimensions of the per-frame tangent space and phases, phases.dims (default: all "
                        "--dims)")
    g.add_argument("--neighbors", type=_positive,
                   help="frames in each local tangent regression, phases.neighbors (default 60)")
    g.add_argument("--seed", type=int, help="random seed, random_state (default 0)")
    b.add_argument("--overwrite", action="store_true", help="write into a folder lipcap cannot prove it wrote; only lipcap's own files there are replaced, none other is deleted")
    b.add_argument("--json", action="store_true", help="print a JSON summary")
    b.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only; no progress bars")
    add_options(b, ManifoldOptions)
    b.set_defaults(func=_build)

    r = msub.add_parser("report", help="plot the paper's figures and write summary.json",
                        description="Write PNG figures of the manifold (scree, structure, geodesics, lip shapes along S, "
                                    "bilabial clusters) and summary.json with every figure quoted.")
    r.add_argument("model", metavar="MODEL", help="model folder written by 'lipcap manifold build'")
    r.add_argument("-o", "--output", "--out", dest="out", required=True, metavar="DIR", help="output folder")
    r.add_argument("--truth", action="store_true",
                   help="also score the phase classification against the sequences' true aperture (extras/aperture_mm, phase)")
    r.add_argument("--overwrite", action="store_true", help="write into a folder lipcap cannot prove it wrote; only lipcap's own files there are replaced, none other is deleted")
    r.add_argument("--json", action="store_true", help="print summary.json to stdout")
    r.set_defaults(func=_report)


def _shorthands(args) -> dict:
    """Option path -> value of the shorthand flags given."""
    out = {path: getattr(args, dest) for dest, (path, _) in SHORTHANDS.items() if getattr(args, dest, None) is not None}
    if out.get("markov.n_states") == "auto":
        out["markov.n_states"] = None
    return out


def _with_flags(message: str, given=None) -> str:
    """A library message naming options, with the shorthand flag of each beside it.

    ``given``: only these option paths (the shorthands on the command line);
    all by default.
    """
    for path, flag in sorted(SHORTHANDS.values(), key=lambda pf: -len(pf[0])):
        if given is None or path in given:
            message = message.replace(f"--set {path}=... and the verb's own flag for it", f"--set {path}=... and {flag}")
            message = message.replace(f"option {path}", f"{flag}, option {path}")
    return message


def _build(args) -> int:
    # lazy: NumPy-heavy, kept out of ``lipcap --help``
    import json

    from lipcap.atomic import check_replaceable
    from lipcap.console import progress_enabled
    from lipcap.outdir import check_output_folder

    from .model import ARTEFACT, ManifoldModel

    given = _shorthands(args)
    try:
        options = options_from_args(args, ManifoldOptions, values=given)
    except UsageError as e:
        raise UsageError(_with_flags(str(e), given)) from None
    from lipcap.executor import current_default

    # a Dask executor (--executor dask://..., dask-local:N) runs the block tasks; a local pool would only add
    # copies to products that use every core already, so they run in this process (docs/manifold.md)
    opened = current_default()
    m = ManifoldModel(options, progress=progress_enabled(args), executor=opened[1] if opened else None)
    check_output_folder(args.out, "the manifold model")
    check_replaceable(args.out, ARTEFACT, overwrite=args.overwrite)  # before the fit, not after it
    try:
        m.fit(args.sequences)
    except LipcapError as e:  # a data-dependent limit of an option: name its flag too
        raise LipcapError(_with_flags(str(e))) from None
    m.save(args.out, overwrite=args.overwrite)
    out = {
        "model": str(args.out),
        "frames": m.n_frames_,
        "coordinates": 3 * m.n_vertices_,
        "n_x": m.n_x_,
        "x_variance_first10": float(m.explained_variance_ratio_[:10].sum()),
        "y_variance_first3": float(m.y_variance_ratio_[:3].sum()),
        "stabilise_residual_mm": float(m.stabilise_residual_mm_.mean()),
        "timings_seconds": m.timings_,
        "options": options.to_dict(),
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"manifold: {out['frames']} frames x {out['coordinates']} coordinates -> {args.out}")
        print(f"  X: {m.components_.shape[0]} components, {m.n_x_} hold {100 * options.pca.x_fraction:.0f}% of the recovered variance")
        print(f"  Y: first 3 dimensions hold {100 * out['y_variance_first3']:.1f}% of the variance of D")
        print(f"  stabilisation residual {out['stabilise_residual_mm']:.3f} mm RMS; built in {m.timings_['total']:.1f} s")
    return 0


def _report(args) -> int:
    # lazy: NumPy- and matplotlib-heavy, kept out of ``lipcap --help``
    import json

    from lipcap.outdir import check_output_folder

    from lipcap.atomic import check_replaceable

    from .model import ManifoldModel
    from .report import REPORT_ARTEFACT, write_report

    check_output_folder(args.out, "the report")  # before loading the model, not after it
    check_replaceable(args.out, REPORT_ARTEFACT, overwrite=args.overwrite)
    m = ManifoldModel.load(args.model)
    summary = write_report(m, args.out, truth=args.truth, overwrite=args.overwrite)
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        print(f"report: {len(summary['figures'])} figures and summary.json in {args.out}")
    return 0


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser("manifold", help="build the manifold at the paper's scale; time, memory, accuracy",
                             description="Generate the synthetic talker's 8-minute set (4,261 vertices), build the manifold "
                                         "with time and peak RSS of every step, and compare the PCA with scikit-learn's "
                                         "randomized PCA on the same F in the same run.")
    p.add_argument("--minutes", type=float, default=8.0, help="length of the generated set (default 8, the paper's)")
    p.add_argument("--vertices", type=_positive, default=4261, help="mesh vertices (default 4261)")
    p.add_argument("--data", metavar="DIR", default=None,
                   help="folder for the generated sequence (kept and reused; a temporary one by default)")
    p.add_argument("--landmarks", type=_positive, default=2000, help="landmarks for the landmark-embedding error (default 2000)")
    p.add_argument("--skip-sklearn", action="store_true", help="skip the scikit-learn baseline")
    p.add_argument("--skip-em", action="store_true", help="skip the EM-PCA timing")
    p.add_argument("--scale", type=_positive_number, default=None, metavar="S",
                   help="instead: build S times the paper's corpus (8 S minutes) with 'lipcap manifold build' in a "
                        "child process; report its time, peak RSS, the route taken and its error against the exact "
                        "embedding of a subsample")
    p.add_argument("--subsample", type=_positive, default=20000,
                   help="--scale: frames of the subsample embedded exactly (default 20000)")
    p.add_argument("--skip-pool", action="store_true",
                   help="--scale: skip timing the block tasks in this process against a local pool of 2")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_options(p, ManifoldOptions)
    p.set_defaults(func=_bench)


def _bench(args) -> int:
    from .bench import run_bench, run_scale_bench  # lazy: the benchmark and the talker, kept out of ``lipcap --help``

    return run_scale_bench(args) if args.scale is not None else run_bench(args)
