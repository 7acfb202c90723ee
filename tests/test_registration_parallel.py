"""Registration's fit through the executor: the same files on one worker and on two, chains kept whole.

One small rendered take (320 x 256, three frames), reconstructed with the
fast SGBM matcher and registered with one round of two iterations (the
code paths of the default, a quarter of its time).
"""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from capture.options import ReconstructOptions
from capture.reconstruct import reconstruct_take
from lipcap.cli import main
from lipcap.meshseq import MeshSequence
from lipcap.parallel import default_jobs, run_tasks
from registration.options import RegisterOptions
from registration.take import register_take
from sample_rigs.template import template_from_truth

CHEAP = RegisterOptions(iterations=2, rounds=1)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = tmp_path_factory.mktemp("regpar")
    take = root / "take"
    assert main(["rig", "render", "--seconds", "0.05", "--width", "320", "--height", "256", "--seed", "7",
                 "--jobs", "1", "--out", str(take)]) == 0
    shutil.copy2(take / "truth" / "rig.yaml", take / "rig.yaml")  # the take's rig: here the true one
    assert reconstruct_take(take, jobs=1, progress=False, options=ReconstructOptions(method="sgbm"))["failures"] == []
    return take, template_from_truth(take, root / "template")


def _files(folder) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("start", ["template", "previous"])
def test_one_worker_and_two_write_the_same_files_byte_for_byte(base, tmp_path, start):
    take, tpl = base
    opts = CHEAP.with_values({"start": start})
    one = register_take(take, tpl, out=tmp_path / "one", jobs=1, progress=False, options=opts)
    two = register_take(take, tpl, out=tmp_path / "two", jobs=2, progress=False, options=opts)
    assert one["redone"] == two["redone"] == {"new": 3}
    a, b = _files(tmp_path / "one"), _files(tmp_path / "two")
    assert len(a) > 5 and a == b
    wa, wb = _files(tmp_path / "one.work"), _files(tmp_path / "two.work")
    assert sorted(wa) == sorted(wb) and [k for k in wa if wa[k] != wb[k]] == []
    assert one["per_frame"] == two["per_frame"]
    # the frames were fitted, not left at their start: the comparison is of real results
    v = MeshSequence(tmp_path / "two").vertices[:]
    assert np.abs(v - MeshSequence(tpl / "mesh").vertices[0]).max() > 0.5


def test_a_changed_frame_in_a_chain_redoes_the_frames_after_it_on_two_workers(base, tmp_path):
    """With start=previous every frame depends on the one before it: one chain, fitted in order in one task."""
    take = tmp_path / "take"
    shutil.copytree(base[0], take)
    opts = CHEAP.with_values({"start": "previous"})
    register_take(take, base[1], jobs=2, progress=False, options=opts)
    ply = take / "surfaces" / "000001.ply"
    other = tmp_path / "sgbm3"
    reconstruct_take(take, frames="1:2", out=str(other), jobs=1, progress=False,
                     options=ReconstructOptions(method="sgbm").with_values({"fuse.stride": 3}))
    shutil.copy2(other / "000001.ply", ply)  # frame 1's surface is another
    s = register_take(take, base[1], jobs=2, progress=False, options=opts)
    assert s["reused"] == 1 and s["redone"] == {"inputs": 1, "previous": 1}
    fresh = register_take(take, base[1], out=tmp_path / "fresh", jobs=1, progress=False, options=opts)
    assert fresh["redone"] == {"new": 3}
    assert _files(take / "registered")["vertices.npy"] == _files(tmp_path / "fresh")["vertices.npy"]


def _threads(task):
    import numba

    return os.environ.get("OMP_NUM_THREADS"), numba.get_num_threads()


def test_pool_workers_share_the_cpus_out_instead_of_each_taking_all(monkeypatch):
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    res = run_tasks(_threads, range(2), jobs=2, progress=False)
    share = max(1, default_jobs() // 2)
    assert [r for _, r, _ in res] == [(str(share), share)] * 2



def _budget(task):
    import threading

    from capture.reconstruct import _per_pair, _within_budget
    from lipcap.parallel import worker_threads

    threads = _within_budget(task)  # what reconstruct_segment gives a task asking for ``task`` threads
    # the pairs of a frame on that many threads: with one, both in the calling thread
    names = _per_pair(lambda: threading.current_thread().name, [(), ()], threads)
    return worker_threads(), threads, names


def test_a_single_threaded_pool_of_one_keeps_its_tasks_on_one_thread(monkeypatch):
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    from lipcap.parallel import process_pool

    with process_pool(1, 1) as ex:
        res = run_tasks(_threads, range(1), executor=ex, progress=False)
        budget, threads, names = ex.submit(_budget, 2).result()
    assert [r for _, r, _ in res] == [("1", 1)]
    assert budget == 1 and threads == 1 and names == ["MainThread", "MainThread"]


def test_each_frame_is_stiffened_by_its_own_surface_noise_and_redone_when_that_changes(base, tmp_path):
    import json

    take = tmp_path / "take"
    shutil.copytree(base[0], take)
    register_take(take, base[1], jobs=2, progress=False, options=CHEAP)
    work = take / "registered.work"
    for f in range(3):
        fusion = json.loads((take / "surfaces" / f"{f:06d}.json").read_text())["fusion"]
        noise2 = fusion["overlap_rms_separation_mm"] ** 2 - fusion["overlap_median_separation_mm"] ** 2
        want = min(max(noise2 / 0.25 ** 2, 0.25), 16.0)  # the rule, worked out here from the record
        assert json.loads((work / f"{f:06d}.json").read_text())["info"]["stiffness_scale"] == pytest.approx(want, rel=5e-3)
    before = MeshSequence(take / "registered").vertices[:]
    rec = take / "surfaces" / "000001.json"
    d = json.loads(rec.read_text())
    d["fusion"]["overlap_rms_separation_mm"] = 1.0  # frame 1 now reads as four times as noisy: 16 times as stiff
    d["fusion"]["overlap_median_separation_mm"] = 0.0
    rec.write_text(json.dumps(d))
    s = register_take(take, base[1], jobs=2, progress=False, options=CHEAP)
    assert s["reused"] == 2 and s["redone"] == {"inputs": 1}
    assert json.loads((work / "000001.json").read_text())["info"]["stiffness_scale"] == 16.0
    after = MeshSequence(take / "registered").vertices[:]
    assert np.abs(after[1] - before[1]).max() > 1e-3 and np.array_equal(after[[0, 2]], before[[0, 2]])
    # scaling off: every frame at the options' own stiffnesses
    register_take(take, base[1], out=tmp_path / "off", jobs=1, progress=False,
                  options=CHEAP.with_values({"noise_reference_mm": None}))
    for f in range(3):
        assert json.loads((tmp_path / "off.work" / f"{f:06d}.json").read_text())["info"]["stiffness_scale"] == 1.0
