"""``lipcap manifold build|report`` and ``lipcap bench manifold``."""

from __future__ import annotations

from lipcap.argtypes import whole_number

__all__ = ["register", "register_bench"]


_positive = whole_number(1)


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
    b.add_argument("--components", type=_positive, default=100, help="X components computed (default 100)")
    b.add_argument("--pca", choices=("subspace", "em"), default="subspace",
                   help="out-of-core PCA: randomized block subspace iteration (default) or EM-PCA (Roweis 1998)")
    b.add_argument("--x-fraction", type=float, default=0.99,
                   help="X components in G: those holding this fraction of the recovered variance (default 0.99)")
    b.add_argument("--n-x", type=_positive, default=None, help="X components in G (overrides --x-fraction)")
    b.add_argument("--dims", type=_positive, default=10, help="task-space dimensions kept (default 10)")
    b.add_argument("--method", choices=("pca", "mds"), default="pca",
                   help="PCA of the rows of D (default, the paper's) or classical MDS of D squared")
    b.add_argument("--landmarks", type=_positive, default=None, metavar="M",
                   help="use distances to M random training frames only (scales past an n x n matrix)")
    b.add_argument("--states", type=_positive, default=200, help="K-means states (default 200)")
    b.add_argument("--state-dims", type=_positive, default=3, help="task-space dimensions for states and tangents (default 3)")
    b.add_argument("--markov-states", type=_markov_states, default="auto",
                   help="K-means states of the Markov model synthesis walks: a number, or 'auto' "
                        "(one per 7 training frames, between --states and 4000; default)")
    b.add_argument("--markov-state-dims", type=_positive, default=4, help="task-space dimensions of the Markov states (default 4)")
    b.add_argument("--tangent-dims", type=_positive, default=None,
                   help="task-space dimensions of the per-frame tangent space and phases (default: all --dims)")
    b.add_argument("--neighbors", type=_positive, default=60, help="frames in each local tangent regression (default 60)")
    b.add_argument("--seed", type=int, default=0, help="random seed")
    b.add_argument("--overwrite", action="store_true", help="write into a folder lipcap cannot prove it wrote; only lipcap's own files there are replaced, none other is deleted")
    b.add_argument("--json", action="store_true", help="print a JSON summary")
    b.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only; no progress bars")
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


def _build(args) -> int:
    import json

    from lipcap.atomic import check_replaceable
    from lipcap.console import progress_enabled
    from lipcap.outdir import check_output_folder

    from .model import ARTEFACT, ManifoldModel

    m = ManifoldModel(args.components, pca_method=args.pca, x_fraction=args.x_fraction, n_x=args.n_x, n_y=args.dims,
                      method=args.method, landmarks=args.landmarks, n_states=args.states, state_dims=args.state_dims,
                      markov_states=args.markov_states, markov_state_dims=args.markov_state_dims,
                      tangent_dims=args.tangent_dims, tangent_neighbors=args.neighbors,
                      random_state=args.seed, progress=progress_enabled(args))
    if not 0 < args.x_fraction <= 1:
        from lipcap.errors import UsageError

        raise UsageError(f"--x-fraction must be in (0, 1], got {args.x_fraction}")
    check_output_folder(args.out, "the manifold model")
    check_replaceable(args.out, ARTEFACT, overwrite=args.overwrite)  # before the fit, not after it
    m.fit(args.sequences)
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
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"manifold: {out['frames']} frames x {out['coordinates']} coordinates -> {args.out}")
        print(f"  X: {m.components_.shape[0]} components, {m.n_x_} hold {100 * m.x_fraction:.0f}% of the recovered variance")
        print(f"  Y: first 3 dimensions hold {100 * out['y_variance_first3']:.1f}% of the variance of D")
        print(f"  stabilisation residual {out['stabilise_residual_mm']:.3f} mm RMS; built in {m.timings_['total']:.1f} s")
    return 0


def _report(args) -> int:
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
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)


def _bench(args) -> int:
    from .bench import run_bench

    return run_bench(args)
