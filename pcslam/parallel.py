"""Work in another process, when the machine has a core for it and it is safe to start one.

pcslam's stages are Python-bound in places (the filter, the association): a second thread
in the same process waits for the interpreter lock, so independent work that must overlap
them runs in a second process. Processes are started with the ``spawn`` context (a fresh
interpreter: no inherited threads or locks from Open3D / KISS-ICP). A spawned process
imports the parent's main module again, so pcslam starts one only when that module is
guarded (:func:`main_is_guarded`); otherwise the work runs in this process, with the same
result.

:class:`ProcessJob` runs one call in a worker process while the caller goes on, forwards
the worker's progress to the caller's callback from a small thread, and turns a worker's
exception or death into a :class:`~pcslam.PcslamError`. The SLAM stage's streaming front
end (:mod:`pcslam.slam.workers`) uses :func:`spawn_context` and :func:`can_spawn` too. Every
worker ends itself when its parent is gone (:func:`exit_with_parent`): a main process
killed without clean-up leaves no workers behind, computing or waiting for input.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import queue
import re
import sys
import threading
import traceback
from collections.abc import Callable
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from pcslam import PcslamError

log = logging.getLogger(__name__)

#: Seconds between checks that a worker still lives while waiting for it.
POLL_S = 0.5


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity where the OS says, else the count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def main_is_guarded() -> bool:
    """Whether a ``spawn`` worker can start without re-running the main script's work.

    A spawned process imports the parent's ``__main__`` module again; a script that does
    its work at module level would run it again there (and fail to start processes of
    its own). True for an interactive session (no main file) and for a main file with an
    ``if __name__ == "__main__":`` guard (the ``pcslam`` command, the scripts, pytest).
    """
    path = getattr(sys.modules.get("__main__"), "__file__", None)
    if path is None:
        return True
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return False
    return re.search(r"__name__\s*==\s*['\"]__main__['\"]", text) is not None


def can_spawn(why: str = "") -> bool:
    """True when a worker process would run beside this one: two or more usable CPUs,
    this process allowed children (not a daemon, as ``multiprocessing.Pool`` workers
    are) and a guarded main module (logged, with ``why``, when the guard is missing)."""
    if usable_cpus() < 2:
        return False
    if mp.current_process().daemon:  # e.g. a multiprocessing.Pool worker: no children
        return False
    if not main_is_guarded():
        log.info(
            "%sstaying in one process: the main script has no `if __name__ == "
            '"__main__":` guard (a worker process would re-import it)',
            f"{why}: " if why else "",
        )
        return False
    return True


def wants_worker(setting: int | str, frames: int | None, min_frames: int, why: str) -> bool:
    """Whether a stage hands work to a worker process under the ``slam.workers`` setting:
    a count above 1 says yes, 1 says no, ``"auto"`` yes when the run (``frames``, when
    known) has at least ``min_frames`` (a worker's start, ~1 s, must pay) and
    :func:`can_spawn` (``why`` names the work in its log line)."""
    if setting != "auto":
        return int(setting) > 1
    if frames is not None and 0 < frames < min_frames:
        return False
    return can_spawn(why)


def one_blas_thread():
    """A context in which numpy's and scipy's BLAS run on one thread (threadpoolctl).

    The SLAM stage's matrices are small (a scan's few hundred correspondences, a filter
    of tens to hundreds of landmarks): OpenBLAS's second thread spins without helping.
    Measured on the office (60 s, seed 0, idle 2-core machine): 13.7 ms wall and 17.3 ms
    CPU per frame with the default two threads, 13.8 ms wall and 13.8 ms CPU with one,
    and the scan-matching worker (``slam.workers: 2``) then has the second core to itself.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def spawn_context():
    """The multiprocessing context pcslam's workers start in."""
    return mp.get_context("spawn")


def exit_with_parent() -> None:
    """In a worker process: end this process as soon as its parent process is gone.

    ``daemon`` workers are stopped by their parent's normal exit only; a parent killed by
    a signal (``kill``, an out-of-memory kill) leaves them running on, or blocked on a
    queue nobody feeds, for ever. A daemon thread waits on the parent's sentinel and exits
    the worker (nothing it would still send has a reader). No-op in a main process.
    """
    parent = mp.parent_process()
    if parent is None:
        return

    def watch() -> None:
        wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="pcslam-exit-with-parent", daemon=True).start()


def _job_main(inq, outq, with_progress: bool) -> None:
    exit_with_parent()
    try:
        fn, args, kwargs = inq.get()
        if with_progress:
            kwargs = dict(kwargs, progress=lambda done, total: outq.put(("progress", done, total)))
        outq.put(("ok", fn(*args, **kwargs), None))
    except BaseException as exc:  # noqa: BLE001 — everything goes back to the parent
        outq.put(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}", None))


class ProcessJob:
    """``fn(*args, **kwargs)`` in a worker process, started at construction.

    ``fn`` and its arguments must be picklable (``fn`` a module-level function). With
    ``progress``, ``fn`` is given a ``progress=(done, total)`` callback whose calls reach
    ``progress`` here (from a forwarding thread). :meth:`result` waits for the value.
    """

    def __init__(
        self,
        fn: Callable[..., Any],
        *args: Any,
        progress: Callable[[int, int], None] | None = None,
        name: str = "pcslam-job",
        **kwargs: Any,
    ) -> None:
        self.name = name
        ctx = spawn_context()
        self._q = ctx.Queue()
        self._inq = ctx.Queue()
        self._done = threading.Event()
        self._outcome: tuple[str, Any] | None = None
        self._proc = ctx.Process(
            target=_job_main,
            args=(self._inq, self._q, progress is not None),
            name=name,
            daemon=True,
        )
        self._proc.start()
        # The call goes through a queue, pickled and sent by its feeder thread: this
        # process goes on while the worker starts up and reads it.
        self._inq.put((fn, args, kwargs))
        self._progress = progress
        self._reader = threading.Thread(target=self._read, name=f"{name}-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                kind, a, b = self._q.get(timeout=POLL_S)
            except queue.Empty:
                if not self._proc.is_alive() and self._q.empty():
                    self._outcome = ("died", self._proc.exitcode)
                    break
                continue
            except (EOFError, OSError):
                self._outcome = ("died", self._proc.exitcode)
                break
            if kind == "progress":
                if self._progress is not None:
                    self._progress(a, b)
                continue
            self._outcome = (kind, a)
            break
        self._done.set()

    def result(self) -> Any:
        """The call's return value; PcslamError when it raised or the worker died."""
        self._done.wait()
        self._reader.join()
        self._proc.join(timeout=10.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        for q in (self._inq, self._q):
            q.close()
            q.join_thread()
        kind, value = self._outcome or ("died", None)
        if kind == "ok":
            return value
        if kind == "error":
            raise PcslamError(f"{self.name} failed in its worker process: {value}")
        raise PcslamError(
            f"{self.name}: the worker process died (exit code {value}) without a result; "
            "run it in this process (one CPU, or no worker) to see the error."
        )
