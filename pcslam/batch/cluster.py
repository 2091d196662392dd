"""Independent tasks on Dask distributed: a local cluster of worker processes, or a real
cluster's scheduler, with retries, and every task's outcome (value or error) kept.

Runs are Python-bound and hold the interpreter lock for most of their time, so the local
cluster is processes, one thread each, one per usable CPU. Dask retries a task that
raised; a :class:`~pcslam.PcslamError` (bad input: a missing file, a refused folder) would
fail the same way again, so it comes back as the task's outcome at once and only the
other failures (a worker that died, a full disk, a bug) are retried.

One worker and no scheduler runs the tasks in this process, one after the other: a
cluster of one process would only add its start-up and a copy of every input.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import logging
import sys
import traceback
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pcslam import PcslamError

log = logging.getLogger(__name__)

#: Seconds to wait for a scheduler given by address before giving up on it.
CONNECT_TIMEOUT_S = 20.0


@dataclass
class Outcome:
    """What became of one task: ``value`` when it returned, else ``error`` (``Type:
    message``), the exception itself and its traceback text."""

    index: int
    task: Any
    value: Any = None
    error: str | None = None
    exception: BaseException | None = None
    traceback: str = ""

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass
class _Refused:
    """A task's PcslamError, returned instead of raised so that Dask does not retry it."""

    exception: BaseException
    traceback: str


def _attempt(fn: Callable[[Any], Any], task: Any) -> Any:
    try:
        return fn(task)
    except PcslamError as exc:
        return _Refused(exc, traceback.format_exc())


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


class ScriptTask:
    """A function of a script file (not an importable module) as a picklable task.

    Dask would pickle a script's function by reference to a module its workers cannot
    import (``__main__``, or the name a test loaded it under). This names it by the
    file's path instead; each worker loads the file once, with its folder on
    ``sys.path`` (a script's sibling modules). The workers need the same file at the same
    path: the same machine, or a shared checkout on a cluster.
    """

    _loaded: dict[str, Any] = {}

    def __init__(self, path: str | Path, name: str) -> None:
        self.path = str(Path(path).resolve())
        self.name = name

    def _module(self):
        module = ScriptTask._loaded.get(self.path)
        if module is None:
            folder = str(Path(self.path).parent)
            if folder not in sys.path:
                sys.path.insert(0, folder)
            digest = hashlib.sha1(self.path.encode()).hexdigest()[:8]
            mod_name = f"_pcslam_script_{Path(self.path).stem}_{digest}"
            spec = importlib.util.spec_from_file_location(mod_name, self.path)
            if spec is None or spec.loader is None:
                raise PcslamError(f"{self.path}: not a Python file a worker can load.")
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = module  # dataclasses look their module up
            spec.loader.exec_module(module)
            ScriptTask._loaded[self.path] = module
        return module

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return getattr(self._module(), self.name)(*args, **kwargs)

    def __repr__(self) -> str:
        return f"ScriptTask({self.path!r}, {self.name!r})"


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A Dask client: of the scheduler at ``scheduler`` (``tcp://HOST:PORT``), or of a
    local cluster of ``workers`` processes (default: the usable CPUs), one thread each,
    shut down on exit."""
    from distributed import Client, LocalCluster

    from pcslam.parallel import usable_cpus

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise PcslamError(
                f"{scheduler}: no Dask scheduler answered ({_error_text(exc)}); check the "
                "address (tcp://HOST:PORT) and that `dask scheduler` runs there."
            ) from None
        with client:
            yield client
        return
    n = usable_cpus() if workers is None else int(workers)
    if n < 1:
        raise PcslamError(f"workers: {n}; give 1 or more.")
    with (
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            # No dashboard, but the scheduler still serves its HTTP routes (health,
            # metrics), at dashboard_address or else port 8787: a second cluster on the
            # machine found it taken and warned. Any free port on loopback instead.
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
            # A run's memory is its own (arrays, not data Dask could spill): Dask's limit
            # per worker (the machine's memory / workers) would kill a long run that the
            # machine has room for, as one run at a time would not be.
            memory_limit=0,
            # Every task's error comes back as its outcome: the workers' own report of
            # it would only repeat it, out of order.
            silence_logs=logging.CRITICAL,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def _in_process(fn, tasks: list, retries: int) -> Iterator[Outcome]:
    for i, task in enumerate(tasks):
        for attempt in range(retries + 1):
            try:
                value = _attempt(fn, task)
            except Exception as exc:  # retried as Dask would, then kept as the outcome
                if attempt < retries:
                    log.info("task %d failed (%s); trying again", i, _error_text(exc))
                    continue
                yield Outcome(i, task, None, _error_text(exc), exc, traceback.format_exc())
                break
            yield _outcome(i, task, value)
            break


def _outcome(i: int, task: Any, value: Any) -> Outcome:
    if isinstance(value, _Refused):
        exc = value.exception
        return Outcome(i, task, None, _error_text(exc), exc, value.traceback)
    return Outcome(i, task, value)


def _from_future(i: int, task: Any, fut) -> Outcome:
    if fut.status == "finished":
        return _outcome(i, task, fut.result())
    if fut.status == "error":
        exc = fut.exception()
        tb = "".join(traceback.format_exception(type(exc), exc, fut.traceback()))
        return Outcome(i, task, None, _error_text(exc), exc, tb)
    exc = PcslamError(f"the cluster dropped the task ({fut.status}).")
    return Outcome(i, task, None, _error_text(exc), exc, "")


def map_tasks(
    fn: Callable[[Any], Any],
    tasks: Iterable[Any],
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    retries: int = 0,
    ordered: bool = False,
    label: str = "pcslam",
) -> Iterator[Outcome]:
    """``fn(task)`` for every task, on Dask: yields each :class:`Outcome` as it finishes
    (in the tasks' order with ``ordered``). A task that raised is retried ``retries``
    times (not for a PcslamError), then yielded with its error; the others go on.

    ``fn`` must be picklable by reference (a module's function, or :class:`ScriptTask`)
    and so must the tasks and values. With ``workers`` 1 and no ``scheduler`` the tasks
    run here, in order. ``label`` names the tasks on the cluster (its dashboard).
    """
    tasks = list(tasks)
    if retries < 0:
        raise PcslamError(f"retries: {retries}; give 0 or more.")
    if scheduler is None and workers is not None and int(workers) <= 1:
        yield from _in_process(fn, tasks, retries)
        return
    from distributed import as_completed

    batch = uuid.uuid4().hex[:8]
    with dask_client(scheduler, workers) as client:
        futures = [
            client.submit(
                _attempt, fn, task, key=f"{label}-{batch}-{i}", retries=retries, pure=False
            )
            for i, task in enumerate(tasks)
        ]
        index = {fut.key: i for i, fut in enumerate(futures)}
        waiting: dict[int, Outcome] = {}
        nxt = 0
        for fut in as_completed(futures):
            i = index[fut.key]
            outcome = _from_future(i, tasks[i], fut)
            fut.release()
            if not ordered:
                yield outcome
                continue
            waiting[i] = outcome
            while nxt in waiting:
                yield waiting.pop(nxt)
                nxt += 1


def run_tasks(
    fn: Callable[[Any], Any],
    tasks: Iterable[Any],
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    retries: int = 0,
    progress: Callable[[int, int], None] | None = None,
    on_done: Callable[[Outcome], None] | None = None,
    label: str = "pcslam",
) -> list[Outcome]:
    """Every task's :class:`Outcome` in the tasks' order (:func:`map_tasks`);
    ``on_done(outcome)`` and ``progress(done, total)`` are called as each finishes."""
    tasks = list(tasks)
    out: list[Outcome | None] = [None] * len(tasks)
    if progress is not None:
        progress(0, len(tasks))
    done = 0
    for outcome in map_tasks(
        fn, tasks, scheduler=scheduler, workers=workers, retries=retries, label=label
    ):
        out[outcome.index] = outcome
        done += 1
        if on_done is not None:
            on_done(outcome)
        if progress is not None:
            progress(done, len(tasks))
    return [o for o in out if o is not None]
