"""``lipcap bench scale``: how the per-frame work scales with the workers of the local pool.

Reconstruction runs its frames, and registration its marker detection,
lifting and fit (per run of dependent frames), through
:func:`lipcap.parallel.run_tasks`, so each stage's seconds on one worker
over its seconds on N workers is the speedup a pool (or a cluster of N
single-threaded workers) gives it. Both are measured on the same take, the
registration on the surfaces of the one-worker reconstruction.
"""

from __future__ import annotations

__all__ = ["register_bench", "run_bench"]


def register_bench(bench_sub) -> None:
    p = bench_sub.add_parser(
        "scale", help="reconstruction and registration seconds on 1 and N workers of the local pool, and the speedups",
        description="Render a small take (or use --take), reconstruct every frame on one worker and on N, "
                    "alternately, then register the template to them on one worker and on N, and report the "
                    "seconds of each (the fastest of --repeats), their ratio and whether the outputs are the same. "
                    "The outputs are written to a temporary folder; nothing is written into --take.")
    p.add_argument("--take", help="an existing take (default: render one into a temporary folder)")
    p.add_argument("--width", type=int, default=640, help="rendered IR width (default 640)")
    p.add_argument("--height", type=int, default=512, help="rendered IR height (default 512)")
    p.add_argument("--frames", type=int, default=12, help="frames rendered and reconstructed (default 12: on fewer the stages' serial parts, reading the template and writing the sequence, weigh more than in a take)")
    p.add_argument("--workers", type=int, default=2, help="the pool size compared with one worker (default 2)")
    p.add_argument("--repeats", type=int, default=1, help="timed runs of each (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)


def _bench(args) -> int:
    from lipcap.benchutil import emit
    from lipcap.errors import UsageError

    for name in ("width", "height", "frames", "workers", "repeats"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name} {getattr(args, name)}: must be at least 1")
    emit(run_bench(take=args.take, width=args.width, height=args.height, frames=args.frames, workers=args.workers,
                   repeats=args.repeats), args.json)
    return 0


def _same_surfaces(a, b) -> bool:
    from pathlib import Path

    pa, pb = sorted(Path(a).glob("*.ply")), sorted(Path(b).glob("*.ply"))
    return bool(pa) and [p.name for p in pa] == [p.name for p in pb] and all(
        x.read_bytes() == y.read_bytes() for x, y in zip(pa, pb))


def run_bench(*, take=None, width: int = 640, height: int = 512, frames: int = 12, workers: int = 2,
              repeats: int = 1) -> dict:
    """Reconstruction and registration seconds on one worker and on ``workers``, measured in the same run.

    Parameters
    ----------
    take : path, optional
        A take to reconstruct (its first ``frames`` frames); by default one
        is rendered into a temporary folder of ``width`` x ``height``.
    workers : int
        The pool compared with one worker.
    repeats : int
        Timed runs of each, alternately; the fastest counts.

    Returns
    -------
    dict
        ``reconstruct_seconds_1_worker``, ``reconstruct_seconds_<N>_workers``,
        ``reconstruct_speedup_<N>_workers`` (the first over the second),
        ``surfaces_identical`` (the runs' meshes byte for byte); the same
        for registration (``register_seconds_1_worker``, ...,
        ``register_speedup_<N>_workers``, ``registered_identical``);
        ``<stage>_seconds_in_process``: the stage run in this process with
        every CPU's threads (``jobs=1``), the reference a single machine
        gets without a pool; ``pool_start_seconds`` (the pools' workers
        started with the stages' modules imported, before any timing); the
        take's size, the CPUs this process may use, and the load average
        (1 minute) before and after.

    Notes
    -----
    The workers of both pools are single-threaded (:func:`lipcap.parallel.process_pool`),
    as the workers of a cluster are (``dask worker --nthreads 1``): the
    speedup is what adding a worker gives, not what a process's threads
    give. Each pool is warmed on the take's first frames before it is timed.
    The template is the take's truth (:func:`sample_rigs.template.template_from_truth`),
    so that ``--take`` needs no ``lipcap template`` run; a take given must be rendered.
    """
    import os
    import tempfile
    from pathlib import Path

    from capture.reconstruct import list_frames
    from lipcap.parallel import default_jobs, process_pool
    from lipcap.rigfile import read_rig
    from lipcap.take import Take

    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="lipcap-bench-scale-") as tmp:
        tmp = Path(tmp)
        if take is None:
            from sample_rigs.take import render_take

            take = render_take(tmp / "take", seconds=frames / 60.0, width=width, height=height, seed=0, progress=False)
        take = Path(take)
        rig_path = Take(take).truth.rig if Take(take).truth.rig.is_file() else Take(take).rig_file(None)
        chosen = list_frames(take, rig=rig_path)[:frames]
        rig = read_rig(rig_path)
        with process_pool(1, 1) as one, process_pool(workers, 1) as many:
            start = _warm(one, 1) + _warm(many, workers)
            rec = _reconstruct_scale(take, tmp, rig_path, chosen, one, many, workers, repeats)
            reg = _register_scale(take, tmp, rig_path, chosen, one, many, workers, repeats)
    plural = "worker" if workers == 1 else "workers"
    out = {"take": str(take) if take.exists() else "rendered (temporary)", "frames": len(chosen),
           "image_size_px": list(rig[rig.pairs[0][0]].size), "cpus": default_jobs(), "threads_per_worker": 1,
           "pool_start_seconds": start}
    for stage, r in (("reconstruct", rec), ("register", reg)):
        out[f"{stage}_seconds_1_worker"] = min(r["1"])
        out[f"{stage}_seconds_{workers}_{plural}"] = min(r["n"])
        out[f"{stage}_speedup_{workers}_{plural}"] = min(r["1"]) / min(r["n"])
        out[f"{stage}_seconds_in_process"] = min(r["inline"])
    out["surfaces_identical"], out["registered_identical"] = rec["identical"], reg["identical"]
    out["load_average_1min_before"], out["load_average_1min_after"] = load_before, os.getloadavg()[0]
    return out


def _warm(ex, workers: int) -> float:
    """Start the pool's workers with both stages' modules imported; the seconds it took."""
    from lipcap.benchutil import warm_pool
    from registration.bench import WORKER_MODULES

    return warm_pool(ex, workers, ("capture.reconstruct", *WORKER_MODULES))


def _timed(fn) -> float:
    import time

    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _alternately(run, prefix: str, one, many, repeats: int) -> dict:
    """Seconds of ``run`` on the pool of one, on the pool of N and in this process, in turn ``repeats`` times.

    The outputs go to ``<prefix>_1``, ``<prefix>_n`` and ``<prefix>_inline``.
    """
    t = {"1": [], "n": [], "inline": []}
    for _ in range(repeats):
        t["1"].append(_timed(lambda: run(f"{prefix}_1", executor=one)))
        t["n"].append(_timed(lambda: run(f"{prefix}_n", executor=many)))
        t["inline"].append(_timed(lambda: run(f"{prefix}_inline", jobs=1)))
    return t


def _reconstruct_scale(take, tmp, rig_path, frames, one, many, workers: int, repeats: int) -> dict:
    """Reconstruction's seconds on each pool and in this process, alternately; whether the surfaces agree."""
    from capture.reconstruct import reconstruct_take
    from lipcap.errors import LipcapError

    def run(out, frames=frames, **where):
        s = reconstruct_take(take, frames=frames, redo=True, progress=False, out=str(tmp / out), rig=rig_path, **where)
        if s["failures"]:
            raise LipcapError(f"{take}: frame {s['failures'][0]['frame']} failed: {s['failures'][0]['error']}")

    # the compiled kernels loaded and the images in the page cache, in this process and in every worker
    run("warm", frames[:1], jobs=1)
    run("warm_1", frames[:1], executor=one)
    run("warm_n", frames[:workers], executor=many)
    t = _alternately(run, "surfaces", one, many, repeats)
    t["identical"] = _same_surfaces(tmp / "surfaces_1", tmp / "surfaces_n") and _same_surfaces(
        tmp / "surfaces_1", tmp / "surfaces_inline")
    return t


def _register_scale(take, tmp, rig_path, frames, one, many, workers: int, repeats: int) -> dict:
    """Registration's seconds on each pool and in this process, alternately; whether the files agree."""
    from registration.take import register_take
    from sample_rigs.template import template_from_truth

    tpl = template_from_truth(take, tmp / "template")
    span = f"{frames[0]}:{frames[-1] + 1}"
    surfaces = tmp / "surfaces_1"

    def run(out, span=span, **where):
        register_take(take, tpl, out=tmp / out, surfaces=surfaces, rig=rig_path, frames=span, redo=True,
                      progress=False, **where)

    run("registered_warm", f"{frames[0]}:{frames[0] + 1}", jobs=1)
    run("registered_warm_1", f"{frames[0]}:{frames[0] + 1}", executor=one)
    warm = frames[:2 * workers]
    run("registered_warm_n", f"{warm[0]}:{warm[-1] + 1}", executor=many)
    t = _alternately(run, "registered", one, many, repeats)
    t["identical"] = _same_files(tmp / "registered_1", tmp / "registered_n") and _same_files(
        tmp / "registered_1", tmp / "registered_inline")
    return t


def _same_files(a, b) -> bool:
    from pathlib import Path

    fa = {p.relative_to(a).as_posix(): p.read_bytes() for p in sorted(Path(a).rglob("*")) if p.is_file()}
    fb = {p.relative_to(b).as_posix(): p.read_bytes() for p in sorted(Path(b).rglob("*")) if p.is_file()}
    return bool(fa) and fa == fb
