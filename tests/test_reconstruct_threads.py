"""Threads per task of ``lipcap reconstruct``: segments on a pool, one thread each, give the threaded run's surfaces."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from capture.reconstruct import _threads_per_task, reconstruct_take, task_threads
from lipcap.parallel import default_jobs
from scenes import make_take


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    root = tmp_path_factory.mktemp("take")
    make_take(root, frames=2, width=320, height=256, noise=1.5, seed=4)
    return root


class _Pool:  # an executor's size as run_tasks reads it
    def __init__(self, n):
        self._max_workers = n


def test_cpus_are_shared_among_the_pools_busy_workers():
    cpus = default_jobs()
    assert _threads_per_task(None, cpus, 10) == 1
    assert _threads_per_task(_Pool(cpus), None, 10) == 1
    assert _threads_per_task(None, 1, 10) == cpus  # inline: the one task has every CPU
    assert _threads_per_task(_Pool(cpus), None, 1) == cpus  # one segment: one busy worker
    assert _threads_per_task(object(), None, 10) is None  # an executor of unknown size (Dask) keeps its settings


def test_task_threads_limits_numba_and_opencv_and_restores_them():
    import cv2
    import numba

    before = numba.get_num_threads(), cv2.getNumThreads()
    with task_threads(1):
        assert numba.get_num_threads() == 1 and cv2.getNumThreads() == 1
    assert (numba.get_num_threads(), cv2.getNumThreads()) == before
    with task_threads(None):
        assert numba.get_num_threads() == before[0]


def test_segments_on_one_thread_each_match_the_threaded_run_and_the_truth(take, tmp_path):
    other = tmp_path / "take"
    shutil.copytree(take / "images", other / "images")
    shutil.copytree(take / "truth", other / "truth")
    shutil.copy(take / "rig.yaml", other / "rig.yaml")
    a = reconstruct_take(take, jobs=1, save_depth=True, progress=False, redo=True)  # this process, all threads
    b = reconstruct_take(other, jobs=2, save_depth=True, progress=False)  # two workers, a segment and a thread each
    assert a["failures"] == b["failures"] == [] and a["done"] == b["done"] == [0, 1]
    from lipcap.rigfile import read_rig

    for frame in (0, 1):
        for cam, _ in read_rig(take / "rig.yaml").pairs:
            za = np.load(take / "depth" / cam / f"{frame:06d}.npy")
            zb = np.load(other / "depth" / cam / f"{frame:06d}.npy")
            truth = np.load(take / "truth" / "depth" / cam / f"{frame:06d}.npy")
            both = np.isfinite(za) & np.isfinite(truth)
            assert both.mean() > 0.05 and np.median(np.abs(za - truth)[both]) < 0.4  # the floor scaled by 4 (test_reconstruct_take)
            np.testing.assert_array_equal(za, zb)
