"""The SLAM stage's front end (scan matching, feature extraction) in worker processes.

The front end depends on the frames only, never on the filter's estimate
(:mod:`pcslam.slam.frontend`), so it can run ahead of the EKF in other processes
(``slam.workers``): each worker follows the serial loop's schedule
(:func:`pcslam.slam.schedule.schedule`) with its own copy of the loop's
:class:`~pcslam.slam.frontend.FrontEnd` on the frames the main process sends it, at most
``depth`` frames ahead of the filter, and the main process's loop takes their results in
frame order. Same code, same inputs, same floating point: the run is bit-identical to the
serial one.

Workers are started with the ``spawn`` context (a fresh interpreter: no inherited
threads or locks from Open3D / KISS-ICP); a worker that raises, or dies, surfaces as a
:class:`~pcslam.PcslamError` in the main process, and the workers are stopped on every
exit path.
"""

from __future__ import annotations

import dataclasses
import queue
import traceback
from collections import deque
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from pcslam import PcslamError
from pcslam.parallel import exit_with_parent, one_blas_thread, spawn_context
from pcslam.slam.frontend import FrontEnd, FrontEndResult, MotionInput
from pcslam.slam.schedule import FrameStep, schedule
from pcslam.types import Frame

#: Seconds between checks that a worker still lives while waiting for its result.
POLL_S = 0.5
#: Seconds without any result from a live worker before giving up on it.
STALL_S = 600.0
#: Frames at most in flight (sent to the workers, not yet taken by the filter).
DEPTH = 64


def front_end(
    front: FrontEnd,
    frames: Iterable[Frame],
    *,
    motion: bool = True,
    features: bool = True,
    send_scan: bool = False,
) -> Iterator[FrontEndResult]:
    """``front``'s results for the frames the filter steps at, on the loop's schedule
    (what :meth:`FrontEnd.result` makes with ``motion``, ``features``, ``send_scan``)."""
    for st in schedule(front.cfg, frames):
        out = front.result(st, motion=motion, features=features, send_scan=send_scan)
        if out is not None:
            yield out


def _worker(role: str, front: FrontEnd, inq, outq) -> None:
    """A worker process: :func:`front_end` on the frames from ``inq`` (``None`` ends)."""
    exit_with_parent()
    try:
        one_blas_thread()  # for the worker's whole life (see its docstring)
        if role != "features" and front.icp_factory is not None:
            front.icp = front.icp_factory()

        def frames():
            while (item := inq.get()) is not None:
                yield item

        runs = front_end(
            front,
            frames(),
            motion=role != "features",
            features=role not in ("icp", "icp+scan"),
            send_scan=role == "icp+scan",
        )
        for out in runs:
            if out.obs is not None:
                # Models by kind (0: line, 1: point): the main process's own objects.
                out.obs = [(z, R, 0 if m is front.line_model else 1) for z, R, m in out.obs]
            outq.put(("ok", out.k, out))
    except BaseException as exc:  # noqa: BLE001 — everything goes back to the main process
        outq.put(("error", -1, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


class ParallelFrontEnd:
    """Worker processes running :func:`front_end` ahead of the main process's filter.

    ``workers`` counts the processes of the SLAM stage, the main one included: 2 is one
    front-end worker for the scan matching (which sends back the deskewed scans; the
    main process extracts the features and runs the filter: the two halves cost about
    the same), 3 or more two (one for the scan matching, one for the features). A slam
    without a scan matcher gets one worker, for the features.

    Use as a context manager; :meth:`feed` wraps the frames (consumed lazily, at most
    ``depth`` ahead of the filter) and :meth:`result` gives the next stepped frame's
    front end.
    """

    def __init__(self, front: FrontEnd, workers: int, *, depth: int = DEPTH) -> None:
        self.front = front  # extracts the features here from the scans of "icp+scan"
        self._calibration: tuple[np.ndarray, int] | None = None
        if front.icp is None:
            roles: tuple[str, ...] = ("features",)
        elif workers >= 3:
            roles = ("icp", "features")
        else:
            roles = ("icp+scan",)  # this process extracts the features from its scans
        self.depth = max(1, int(depth))
        sent = front.for_worker()
        ctx = spawn_context()
        self._procs: list[tuple[str, Any, Any, Any]] = []
        try:
            for role in roles:
                inq, outq = ctx.Queue(), ctx.Queue()
                proc = ctx.Process(
                    target=_worker,
                    args=(role, sent, inq, outq),
                    name=f"pcslam-frontend-{role}",
                    daemon=True,
                )
                proc.start()
                self._procs.append((role, proc, inq, outq))
        except BaseException:
            self.close(abort=True)
            raise
        self._closed = False

    def __enter__(self) -> ParallelFrontEnd:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(abort=exc_type is not None)

    def feed(self, frames: Iterable[Frame]) -> Iterator[Frame]:
        """The frames, each sent to the workers up to ``depth`` frames before it is
        yielded (only what the front end reads: the stamp, odometry and horizontal scan)."""
        buf: deque = deque()
        for frame in frames:
            slim = dataclasses.replace(frame, scan_v=None, truth=None)
            for _, _, inq, _ in self._procs:
                inq.put(slim)
            buf.append(frame)
            if len(buf) >= self.depth:
                yield buf.popleft()
        # The end marker now: the schedule holds each frame until the next one is in (or
        # the frames end), so the workers' last frame waits for it.
        self._end()
        while buf:
            yield buf.popleft()

    def _end(self) -> None:
        """Send the workers the end marker, once."""
        if getattr(self, "_ended", False):
            return
        self._ended = True
        for _, proc, inq, _ in self._procs:
            if proc.is_alive():
                try:
                    inq.put(None)
                except (OSError, ValueError):
                    pass

    def result(self, st: FrameStep) -> FrontEndResult | None:
        """Frame ``st.k``'s front end (None between filter steps), from every worker:
        the wheels' motion where no worker matches scans, the features extracted here
        where no worker extracts them (from the scan a worker deskewed)."""
        if st.prev is not None and not st.step:
            return None
        out = FrontEndResult(st.k)
        for role, proc, _, outq in self._procs:
            out = out.merged(self._take(st.k, role, proc, outq))
        if out.obs is not None:
            models = (self.front.line_model, self.front.point_model)
            out.obs = [(z, R, models[tag]) for z, R, tag in out.obs]
        if st.prev is not None and out.motion is None:
            out.motion = MotionInput(st.u, st.q, np.zeros(3))
        if out.motion is not None and out.motion.calibration is not None:
            self._calibration = out.motion.calibration
        if st.landmarks and out.obs is None:
            scan = out.scan if out.scan is not None else st.frame.scan_h
            out.obs, out.extents = self.front.observe(scan)
        return out

    def final_calibration(self) -> tuple[np.ndarray, int] | None:
        """The workers' wheel calibration after the last step: its ``(params, steps)``."""
        return self._calibration

    @staticmethod
    def _take(k: int, role: str, proc, outq) -> FrontEndResult:
        """Frame ``k``'s result from the worker of ``role``."""
        waited = 0.0
        while True:
            try:
                kind, got, payload = outq.get(timeout=POLL_S)
                break
            except queue.Empty:
                waited += POLL_S
                if not proc.is_alive():
                    raise PcslamError(
                        f"frame {k}: the SLAM front-end worker ({role}) died (exit code "
                        f"{proc.exitcode}) without a result; run with slam.workers: 1 "
                        "to see the error in this process."
                    ) from None
                if waited > STALL_S:
                    raise PcslamError(
                        f"frame {k}: no result from the SLAM front-end worker ({role}) "
                        f"in {STALL_S:.0f} s."
                    ) from None
        if kind == "error":
            raise PcslamError(f"frame {k}: the SLAM front-end worker ({role}) failed: {payload}")
        if got != k:
            raise PcslamError(
                f"the SLAM front-end worker ({role}) gave frame {got} where frame {k} "
                "was expected (out of step with the filter)."
            )
        return payload

    def close(self, abort: bool = False) -> None:
        """Stop the workers: an end marker and a short wait, then terminate."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        if not abort:
            self._end()
        for _, proc, inq, outq in self._procs:
            proc.join(timeout=0.2 if abort else 5.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5.0)
            for q in (inq, outq):
                q.cancel_join_thread()
                q.close()
