"""The SLAM stage's front end (scan matching, feature extraction) in worker processes.

Scan matching and the horizontal scan's features depend on the frames only, never on the
filter's estimate: the ICP's initial guess is the wheel increment and its map is its own,
RANSAC draws from a stream only the features use, in frame order, and the pillars are
deterministic. So they can run ahead of the EKF in other processes (``slam.workers``):
:func:`front_end` follows the serial loop's schedule (:func:`pcslam.slam.schedule.schedule`:
which frames the filter steps at, which steps use landmarks, the wheel increments
compounded between steps) and its deskew, the workers run it on
the frames the main process sends them, at most ``depth`` frames ahead of the filter, and
the main process's loop takes their results in frame order. Same code, same inputs, same
floating point: the run is bit-identical to the serial one.

Workers are started with the ``spawn`` context (a fresh interpreter: no inherited
threads or locks from Open3D / KISS-ICP); a worker that raises, or dies, surfaces as a
:class:`~pcslam.PcslamError` in the main process, and the workers are stopped on every
exit path.
"""

from __future__ import annotations

import queue
import traceback
from collections import deque
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any

from pcslam import PcslamError
from pcslam.parallel import exit_with_parent, one_blas_thread, spawn_context

if TYPE_CHECKING:
    from pcslam.slam.loop import SlamLoop
    from pcslam.types import Frame

#: Seconds between checks that a worker still lives while waiting for its result.
POLL_S = 0.5
#: Seconds without any result from a live worker before giving up on it.
STALL_S = 600.0
#: Frames at most in flight (sent to the workers, not yet taken by the filter).
DEPTH = 64
#: Attributes of SlamLoop a worker does not need (or cannot be pickled).
_NOT_SENT = ("icp", "planes", "icp_factory", "plane_rng", "last_extents")


def front_end(
    slam: SlamLoop,
    frames: Iterable[Frame],
    *,
    icp: bool = True,
    features: bool = True,
    send_scan: bool = False,
) -> Iterator[tuple[int, dict[str, Any]]]:
    """The front end of :meth:`SlamLoop.run`, frame by frame, without the filter.

    Yields ``(k, out)`` for every frame the filter steps at (:func:`~pcslam.slam.schedule`):
    with ``icp``, ``u``, ``q``, ``scan_weight`` and the scan matching's ``events`` (when
    the slam has a scan matcher); with ``features``, at the steps that use landmarks,
    ``obs`` as ``(z, R, tag)`` (tag 0: line, 1: point) and their ``extents``; with
    ``send_scan``, at those steps, ``scan``: the deskewed scan (for features extracted
    elsewhere).
    """
    from pcslam.slam.schedule import schedule

    matcher = slam.icp if icp else None
    for st in schedule(slam.cfg, frames):
        out: dict[str, Any] = {}
        scan = st.frame.scan_h
        if st.prev is None:
            if matcher is not None:
                matcher.step(scan)
        elif not st.step:
            continue
        else:
            scan = slam.deskewed(st.frame, st.deskew_u, st.deskew_dt)
            if matcher is not None and slam._pose_model:
                # the filter updates with it
                pose, out["u_pose"], out["q_pose"] = slam._match_pose(scan, st.u, st.q, st.span)
                out["icp_pose"] = pose
            elif matcher is not None:
                events: list[dict[str, Any]] = []
                u, q, weight = slam._scan_matching(scan, st.u, st.q, st.k, events, st.span)
                out.update(u=u, q=q, scan_weight=weight, events=events)
            if matcher is not None and slam.calibration is not None:
                out["calibration"] = (slam.calibration.params, slam.calibration.steps)
            if st.landmarks and send_scan:
                out["scan"] = scan  # deskewed: the features elsewhere need not do it again
        if features and st.landmarks:
            obs = slam.observe(scan)
            out["obs"] = [(z, R, 0 if m is slam.line_model else 1) for z, R, m in obs]
            out["extents"] = slam.last_extents
        yield st.k, out


def _worker(role: str, state: dict, icp_factory, inq, outq) -> None:
    """A worker process: :func:`front_end` on the frames from ``inq`` (``None`` ends)."""
    exit_with_parent()
    try:
        from pcslam.slam.loop import SlamLoop

        one_blas_thread()  # for the worker's whole life (see its docstring)
        slam = SlamLoop.__new__(SlamLoop)
        slam.__dict__.update(state)
        slam.icp = icp_factory() if (role != "features" and icp_factory is not None) else None

        def frames():
            while (item := inq.get()) is not None:
                yield item

        runs = front_end(
            slam,
            frames(),
            icp=role != "features",
            features=role not in ("icp", "icp+scan"),
            send_scan=role == "icp+scan",
        )
        for k, out in runs:
            outq.put(("ok", k, out))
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

    def __init__(self, slam: SlamLoop, workers: int, *, depth: int = DEPTH) -> None:
        if slam.icp is None:
            roles: tuple[str, ...] = ("features",)
        elif workers >= 3:
            roles = ("icp", "features")
        else:
            roles = ("icp+scan",)  # this process extracts the features from its scans
        self.depth = max(1, int(depth))
        state = {k: v for k, v in vars(slam).items() if k not in _NOT_SENT}
        ctx = spawn_context()
        self._procs: list[tuple[str, Any, Any, Any]] = []
        try:
            for role in roles:
                inq, outq = ctx.Queue(), ctx.Queue()
                proc = ctx.Process(
                    target=_worker,
                    args=(role, state, getattr(slam, "icp_factory", None), inq, outq),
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
        import dataclasses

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

    def result(self, k: int) -> dict[str, Any]:
        """Frame ``k``'s front end (a frame the filter steps at), from every worker."""
        out: dict[str, Any] = {}
        for role, proc, _, outq in self._procs:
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
                raise PcslamError(
                    f"frame {k}: the SLAM front-end worker ({role}) failed: {payload}"
                )
            if got != k:
                raise PcslamError(
                    f"the SLAM front-end worker ({role}) gave frame {got} where frame {k} "
                    "was expected (out of step with the filter)."
                )
            out.update(payload)
        return out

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
