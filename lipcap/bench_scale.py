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
    p.add_argument("--frames", type=int, default=4, help="frames rendered and reconstructed (default 4)")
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


def run_bench(*, take=None, width: int = 640, height: int = 512, frames: int = 4, workers: int = 2,
              repeats: int = 1) -> dict:
    """Reconstruction seconds on one worker and on ``workers``, measured in the same run.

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
        ``surfaces_identical`` (the two runs' meshes byte for byte); the same
        for registration (``register_seconds_1_worker``, ...,
        ``register_speedup_<N>_workers``, ``registered_identical``), on a pool
        of N whose workers are started with the stage's modules imported, then warmed on two frames per worker,
        before it is timed (its start:
        ``register_pool_start_seconds``); the take's size, the CPUs this
        process may use, and the load average (1 minute) before and after.

    Notes
    -----
    The template is the take's truth (:func:`sample_rigs.template.template_from_truth`),
    so that ``--take`` needs no ``lipcap template`` run; a take given must be rendered.
    """
    import os
    import tempfile
    import time
    from pathlib import Path

    from capture.reconstruct import list_frames, reconstruct_take
    from lipcap.parallel import default_jobs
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

        def run(n, out, frames=chosen):
            t0 = time.perf_counter()
            s = reconstruct_take(take, frames=frames, jobs=n, redo=True, progress=False, out=str(tmp / out),
                                 rig=rig_path)
            if s["failures"]:
                from lipcap.errors import LipcapError

                raise LipcapError(f"{take}: frame {s['failures'][0]['frame']} failed: {s['failures'][0]['error']}")
            return time.perf_counter() - t0

        run(1, "warm", chosen[:1])  # the compiled kernels cached and loaded, the images in the page cache
        t1, tn = [], []
        for _ in range(repeats):
            t1.append(run(1, "surfaces_1"))
            tn.append(run(workers, "surfaces_n"))
        same = _same_surfaces(tmp / "surfaces_1", tmp / "surfaces_n")
        reg = _register_scale(take, tmp, rig_path, chosen, workers, repeats)
    plural = "worker" if workers == 1 else "workers"
    return {
        "take": str(take) if take.exists() else "rendered (temporary)", "frames": len(chosen),
        "image_size_px": list(rig[rig.pairs[0][0]].size), "cpus": default_jobs(),
        "reconstruct_seconds_1_worker": min(t1), f"reconstruct_seconds_{workers}_{plural}": min(tn),
        f"reconstruct_speedup_{workers}_{plural}": min(t1) / min(tn), "surfaces_identical": same,
        "register_seconds_1_worker": min(reg["1"]), f"register_seconds_{workers}_{plural}": min(reg["n"]),
        f"register_speedup_{workers}_{plural}": min(reg["1"]) / min(reg["n"]),
        "registered_identical": reg["identical"], "register_pool_start_seconds": reg["start"],
        "load_average_1min_before": load_before, "load_average_1min_after": os.getloadavg()[0],
    }


def _register_scale(take, tmp, rig_path, frames, workers: int, repeats: int) -> dict:
    """Registration's seconds on one worker (this process) and on a warmed pool of ``workers``, alternately."""
    import time

    from lipcap.benchutil import warm_pool
    from lipcap.parallel import shared_executor
    from registration.bench import WORKER_MODULES
    from registration.take import register_take
    from sample_rigs.template import template_from_truth

    tpl = template_from_truth(take, tmp / "template")
    span = f"{frames[0]}:{frames[-1] + 1}"
    surfaces = tmp / "surfaces_1"

    def run(out, span=span, **where):
        t0 = time.perf_counter()
        register_take(take, tpl, out=tmp / out, surfaces=surfaces, rig=rig_path, frames=span, redo=True,
                      progress=False, **where)
        return time.perf_counter() - t0

    run("registered_warm", f"{frames[0]}:{frames[0] + 1}", jobs=1)  # this process's modules and kernels loaded
    t1, tn = [], []
    with shared_executor(jobs=workers) as ex:
        # every worker started (a pool starts them as tasks come) with the stage's modules imported, then warmed
        start = warm_pool(ex, workers, WORKER_MODULES) if workers > 1 else 0.0
        warm = frames[:2 * workers]
        run("registered_warm_n", f"{warm[0]}:{warm[-1] + 1}", executor=ex)
        for _ in range(repeats):
            t1.append(run("registered_1", jobs=1))
            tn.append(run("registered_n", executor=ex))
    same = _same_files(tmp / "registered_1", tmp / "registered_n")
    return {"1": t1, "n": tn, "identical": same, "start": start}


def _same_files(a, b) -> bool:
    from pathlib import Path

    fa = {p.relative_to(a).as_posix(): p.read_bytes() for p in sorted(Path(a).rglob("*")) if p.is_file()}
    fb = {p.relative_to(b).as_posix(): p.read_bytes() for p in sorted(Path(b).rglob("*")) if p.is_file()}
    return bool(fa) and fa == fb
