"""Work in a worker process: the value comes back, progress reaches the caller, a failure
or a death is a clear PcslamError, and nothing is left running."""

from __future__ import annotations

import math
import multiprocessing
import os

import pytest

from pcslam import PcslamError
from pcslam.parallel import ProcessJob


def _count(n: int, *, scale: float, progress=None) -> list[float]:
    out = []
    for i in range(n):
        out.append(scale * i)
        if progress is not None:
            progress(i + 1, n)
    return out


def test_the_value_and_the_progress_come_back():
    seen = []
    job = ProcessJob(_count, 5, scale=2.0, progress=lambda d, t: seen.append((d, t)))
    assert job.result() == [0.0, 2.0, 4.0, 6.0, 8.0]
    assert seen == [(i, 5) for i in range(1, 6)]
    assert not multiprocessing.active_children()


def test_an_exception_in_the_worker_is_a_pcslam_error():
    with pytest.raises(PcslamError, match="math domain error"):
        ProcessJob(math.sqrt, -1.0, name="root").result()
    assert not multiprocessing.active_children()


def test_a_dead_worker_is_a_pcslam_error():
    with pytest.raises(PcslamError, match="exit code 3"):
        ProcessJob(os._exit, 3, name="exit").result()
    assert not multiprocessing.active_children()


def _spawn_allowed(_):
    from pcslam import parallel

    # Two CPUs and a guarded main: only the worker's being a daemon can say no.
    parallel.usable_cpus = lambda: 2
    parallel.main_is_guarded = lambda: True
    return parallel.can_spawn()


def test_a_pool_worker_does_not_start_workers_of_its_own():
    # multiprocessing.Pool workers are daemons, which may not have children: the SLAM
    # stage must then stay in one process instead of failing.
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        assert pool.map(_spawn_allowed, [0]) == [False]


def _start_a_job_and_die(pids) -> None:
    # A main process that starts a long job, then is killed without any clean-up.
    import time

    job = ProcessJob(time.sleep, 600.0, name="orphan")
    pids.put(job._proc.pid)
    pids.close()
    pids.join_thread()  # the pid is sent before the hard exit
    os._exit(0)


def _running(pid: int) -> bool:
    # Gone, or a zombie waiting to be reaped ("State:\tZ (zombie)"), is not running.
    try:
        with open(f"/proc/{pid}/status") as f:
            return not any(line.startswith("State:") and "zombie" in line for line in f)
    except (FileNotFoundError, ProcessLookupError):  # gone before or while reading
        return False


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc")
def test_a_worker_ends_when_its_parent_is_killed():
    import time

    ctx = multiprocessing.get_context("spawn")
    pids = ctx.Queue()
    parent = ctx.Process(target=_start_a_job_and_die, args=(pids,))
    parent.start()
    pid = pids.get(timeout=60)
    parent.join(timeout=60)
    assert parent.exitcode == 0
    deadline = time.monotonic() + 60.0
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    alive = _running(pid)
    if alive:
        os.kill(pid, 9)
    assert not alive, "the job's worker outlived its killed parent"
