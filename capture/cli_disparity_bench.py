"""``lipcap bench disparity``: arguments to :func:`capture.bench_disparity.run_bench`.

The benchmark module is imported by the handler only (it is a benchmark, and
``lipcap --help`` need not load it).
"""

from __future__ import annotations

from capture.photo import PhotoOptions
from lipcap.options import add_options, options_from_args

__all__ = ["register_bench"]


def register_bench(bench_sub) -> None:
    """Add ``lipcap bench disparity`` to the ``lipcap bench`` sub-commands."""
    b = bench_sub.add_parser(
        "disparity", help="census-sgm against a tuned StereoSGBM on the Middlebury Motorcycle pair",
        description="Match scikit-image's Middlebury 2014 Motorcycle pair with census-sgm (the photograph "
                    "matcher of lipcap disparity, capture.photo.match_photograph) and with a tuned OpenCV "
                    "StereoSGBM, in the same run, and report bad-2 (holes counted as bad), end-point error over "
                    "matched pixels, matched share and seconds: over the whole pair, the tuning columns (left "
                    "60 %), the held-out columns, the pair with noise and the pair with an exposure difference.")
    b.add_argument("--repeats", type=int, default=1, help="timed runs of each matcher (default 1; median reported)")
    b.add_argument("--json", action="store_true")
    add_options(b, PhotoOptions)
    b.set_defaults(func=_bench)


def _bench(args) -> int:
    from lipcap.benchutil import emit
    from lipcap.errors import LipcapError, UsageError

    options = options_from_args(args, PhotoOptions)
    if args.repeats < 1:
        raise UsageError(f"--repeats {args.repeats}: must be at least 1")
    try:
        import skimage  # noqa: F401  (the pair ships with scikit-image)
    except ImportError as e:
        raise LipcapError("lipcap bench disparity needs scikit-image (pip install scikit-image)") from e
    from capture.bench_disparity import run_bench

    emit(run_bench(repeats=args.repeats, options=options), args.json)
    return 0
