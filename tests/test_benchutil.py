"""The benchmark helpers: peak memory of a step, children included."""

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from lipcap.benchutil import PeakMemory


def _hold(mb: int) -> int:
    a = np.ones(mb * 2**20 // 8)  # touched: resident
    time.sleep(1.0)
    return int(a.size)


def test_peak_memory_counts_the_workers_of_a_process_pool():
    with PeakMemory() as idle:
        time.sleep(0.2)
    with PeakMemory() as busy:
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as ex:
            ex.submit(_hold, 400).result()
    # the worker's 400 MB array (plus its interpreter) on top of this process
    assert busy.peak_mb > idle.peak_mb + 380
