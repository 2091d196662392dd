"""The pose-graph back end beside the filter (``slam.backend: graph``).

The filter is the local estimator: between two keyframes its estimate of the motion —
wheels, scan matching and landmarks together — is good, and its uncertainty of that
motion is exact to first order when the filter holds a copy of the pose it had at the
last keyframe (stochastic cloning: :meth:`pcslam.ekf.EkfFilter.clone_robot`), since the
copy and the robot stay correlated through every update between. Each keyframe adds that
motion to a pose graph (:class:`pcslam.graph.PoseGraph`) as a relative-pose factor with
the clone's joint covariance, keeps its scan, and looks for a loop closure
(:class:`pcslam.graph.closures.LoopCloser`). The graph never feeds back into the filter:
the filter stays a local, consistent estimator, and the graph holds the global shape.

The run's poses are the graph's: each frame is placed by the filter's motion since its
keyframe, corrected by the graph's view of that keyframe, the correction blended along
the path between two keyframes so that the path has no steps where the graph moved one
keyframe more than the next. Their covariances are the graph's too
(:meth:`GraphBackend.covariances`): the keyframe's marginal composed with the filter's
covariance of the motion since it, which the clone gives at every frame.
"""

from __future__ import annotations

import math

import numpy as np

from pcslam import PcslamError
from pcslam.ekf import EkfFilter
from pcslam.ekf.models import motion_jacobians
from pcslam.geometry.se2 import compose, relative, relative_jacobians, wrap_angle
from pcslam.graph import PoseGraph
from pcslam.graph.closures import LoopCloser

__all__ = ["GraphBackend"]

#: The likelihood field's cells and the keyframe scans' thinning, m.
RESOLUTION = 0.05
#: The widest loop-closure search (m, m, rad): its cost grows with the window's area.
MAX_WINDOW = (2.0, 2.0, 0.5)
#: Loop closures pass the chi-square gate at this quantile (3 DoF) of their innovation.
GATE = 0.999
#: iSAM2 relinearisations after a loop closure (a closure moves much of the graph).
CLOSURE_ITERATIONS = 3
#: Added to each keyframe factor's covariance (m², m², rad²): a turn on the spot is
#: certain to micrometres across the track, and such directions beside centimetre ones
#: make the graph's linear systems too ill-conditioned to solve; a millimetre is far
#: below anything the graph corrects.
FACTOR_FLOOR = np.diag([1e-6, 1e-6, 1e-8])
#: What the first pose's prior adds to the filter's covariance (which may be exact), m²,
#: m², rad²: it keeps the graph's system well posed.
PRIOR_WIDENING = np.diag([1e-12, 1e-12, 1e-14])


def _turned(cov: np.ndarray, angle: float) -> np.ndarray:
    """A pose covariance with its translation turned by ``angle``: ``T cov Tᵀ``."""
    c, s = math.cos(float(angle)), math.sin(float(angle))
    t = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = t @ cov @ t.T
    return 0.5 * (out + out.T)


def _tangent(z: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """A relative pose's covariance moved from additive ``(x, y, theta)`` perturbations
    in the start frame to the end pose's tangent space (GTSAM's)."""
    return _turned(cov, -float(z[2]))


def _world(pose: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """A pose's covariance moved from its tangent space (GTSAM's right perturbation, in
    the pose's own frame) to additive ``(x, y, theta)`` perturbations in the world: the
    reverse of :func:`_tangent`'s map, at the pose's heading."""
    return _turned(cov, float(pose[2]))


def _relative(x: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The robot's pose seen from the clone, from their stacked mean (6,) and joint
    covariance (6, 6): the relative pose and its covariance (additive, in the clone's
    frame)."""
    j_a, j_b = relative_jacobians(x[:3], x[3:])
    jac = np.hstack([j_a, j_b])
    out = jac @ cov @ jac.T
    return relative(x[:3], x[3:]), 0.5 * (out + out.T)


def _keyframe_of(frames: np.ndarray, f: int) -> int:
    """The keyframe a frame is placed from: the last at or before it (the first before
    the first keyframe)."""
    return min(max(int(np.searchsorted(frames, f, side="right")) - 1, 0), len(frames) - 1)


class GraphBackend:
    """Keyframes of the filter in a pose graph, with loop closures from their scans.

    Parameters
    ----------
    keyframe_distance : float, m — travel that makes a new keyframe.
    keyframe_angle : float, rad — or turn.
    """

    BLOCK = "keyframe"

    def __init__(self, *, keyframe_distance: float, keyframe_angle: float) -> None:
        self.keyframe_distance = float(keyframe_distance)
        self.keyframe_angle = float(keyframe_angle)
        self.graph: PoseGraph | None = None
        self.closer: LoopCloser | None = None
        #: Frame index and the filter's pose at each keyframe.
        self.frames: list[int] = []
        self.filter_poses: list[np.ndarray] = []
        #: Each frame's covariance of the filter's motion since its keyframe (additive,
        #: in the keyframe's frame), in the order the frames are recorded.
        self.motion_covs: list[np.ndarray] = []
        self._travel = 0.0
        self._last_pose: np.ndarray | None = None

    @classmethod
    def from_config(cls, cfg) -> GraphBackend:
        """From the ``graph`` section of a :class:`~pcslam.config.PcslamConfig`."""
        return cls(keyframe_distance=cfg.keyframe_distance, keyframe_angle=cfg.keyframe_angle)

    def start(self, k: int, filt: EkfFilter, points: np.ndarray) -> None:
        """The first keyframe at frame ``k``: the graph's origin is the filter's first pose."""
        filt.clone_robot(self.BLOCK)
        cov = filt.pose_cov
        # The first pose defines the map's frame: a prior a little wider than the
        # filter's own.
        self.graph = PoseGraph(filt.pose, cov + PRIOR_WIDENING)
        self.closer = LoopCloser(
            resolution=RESOLUTION,
            gate=GATE,
            cauchy=1.0,
            max_window=MAX_WINDOW,
        )
        self.closer.add(k, points, 0.0)
        self.frames.append(int(k))
        self.filter_poses.append(filt.pose.copy())
        self.motion_covs.append(np.zeros((3, 3)))  # the frame is its keyframe
        self._last_pose = filt.pose.copy()

    def is_keyframe(self, filt: EkfFilter) -> bool:
        """Whether the filter has moved far enough from the last keyframe."""
        x, _ = filt.joint(self.BLOCK)
        return self._far(relative(x, filt.pose))

    def _far(self, z: np.ndarray) -> bool:
        return math.hypot(z[0], z[1]) >= self.keyframe_distance or abs(z[2]) >= self.keyframe_angle

    def step(self, k: int, filt: EkfFilter, points) -> bool:
        """After the filter's step at frame ``k`` (recorded): a new keyframe if it moved
        far enough (its scan's points in the base frame, ``points()`` (n, 2), taken only
        then); returns whether a keyframe was made."""
        pose = filt.pose
        self._travel += math.hypot(*(pose[:2] - self._last_pose[:2]))
        self._last_pose = pose.copy()
        z, rel_cov = _relative(*filt.joint(self.BLOCK, "robot"))
        if not self._far(z):
            self.motion_covs.append(rel_cov)
            return False
        z_cov = _tangent(z, rel_cov) + FACTOR_FLOOR
        graph = self.graph
        j = graph.add(compose(graph.pose(len(graph) - 1), z), z, z_cov)
        self.closer.add(k, points(), self._travel)
        graph.update()
        if self.closer.close(graph, j):
            graph.update(CLOSURE_ITERATIONS)
        filt.clone_robot(self.BLOCK)
        self.frames.append(int(k))
        self.filter_poses.append(filt.pose.copy())
        self.motion_covs.append(np.zeros((3, 3)))
        return True

    def between(self, filt: EkfFilter, u, q, depends) -> None:
        """A frame between filter steps (recorded at the filter's pose moved by ``u``,
        ``q`` and ``depends``, as :meth:`EkfFilter.preview` moves it): its motion since
        the keyframe's covariance, the clone's correlation with the prediction kept."""
        self.motion_covs.append(_relative(*filt.preview_joint(self.BLOCK, u, q, depends))[1])

    def corrected(self, poses: np.ndarray) -> np.ndarray:
        """The frames' filter poses (n, 3) placed by the graph.

        A frame between keyframes ``i`` and ``i + 1`` is placed twice: by the filter's
        motion from ``i`` on the graph's ``i``, and by its motion back from ``i + 1`` on
        the graph's ``i + 1``; the two, a short way apart, are blended by its share of the
        travel between the keyframes. Before the first keyframe and after the last, the
        one keyframe places it.
        """
        poses = np.asarray(poses, dtype=float)
        if self.graph is None or not self.frames:
            return poses.copy()
        kf_graph = self.graph.poses()
        kf_filter = np.asarray(self.filter_poses)
        frames = np.asarray(self.frames)
        travel = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
        out = np.empty_like(poses)
        for f in range(len(poses)):
            i = _keyframe_of(frames, f)
            here = compose(kf_graph[i], relative(kf_filter[i], poses[f]))
            if i + 1 >= len(frames) or f <= frames[i]:
                out[f] = here
                continue
            a, b = frames[i], frames[i + 1]
            nxt = compose(kf_graph[i + 1], relative(kf_filter[i + 1], poses[f]))
            span = travel[b] - travel[a]
            w = (travel[f] - travel[a]) / span if span > 0 else (f - a) / (b - a)
            d = nxt - here
            d[2] = wrap_angle(d[2])
            out[f] = here + w * d
            out[f, 2] = wrap_angle(out[f, 2])
        return out

    def covariances(self, poses: np.ndarray) -> np.ndarray:
        """The covariances (n, 3, 3) of :meth:`corrected`'s poses, from the frames' filter
        poses (n, 3) as recorded: keyframe ``i``'s marginal in the graph (taken once, here,
        for the keyframes only) composed with the filter's covariance of the motion since
        ``i`` (:attr:`motion_covs`), by the Jacobians of the placement ``g_i ⊕ r``.

        A frame between two keyframes gets the covariance of its placement from the one
        before, not of the blend :meth:`corrected` writes: the filter's clone gives the
        motion from keyframe ``i`` exactly, but the motion back from ``i + 1`` would need
        the filter's joint of this frame and that later one, which it never holds. The
        two placements differ only by what the graph moved the one keyframe against the
        next, which is small beside either's spread, so the blend is scored against the
        spread of the placement it starts from.

        The marginals are the graph's own: its factors, the filter's motions from one
        keyframe to the next, are taken as independent, whereas a filter with a map
        knows them anti-correlated (each is a difference of two pose errors that the map
        bounds), so where the map held the filter, the marginals grow along the chain
        faster than the error does and the covariance is conservative.
        """
        poses = np.asarray(poses, dtype=float)
        if self.graph is None or not self.frames:
            raise PcslamError("the pose graph has no keyframes: it places no frame.")
        if len(self.motion_covs) != len(poses):
            raise PcslamError(
                f"the pose graph kept {len(self.motion_covs)} frames' motion covariances "
                f"for {len(poses)} recorded poses: a frame was recorded past the back end."
            )
        kf_graph = self.graph.poses()
        marginals = [_world(kf_graph[i], self.graph.marginal(i)) for i in range(len(kf_graph))]
        kf_filter = np.asarray(self.filter_poses)
        frames = np.asarray(self.frames)
        out = np.empty((len(poses), 3, 3))
        for f in range(len(poses)):
            i = _keyframe_of(frames, f)
            j_g, j_r = motion_jacobians(kf_graph[i], relative(kf_filter[i], poses[f]))
            cov = j_g @ marginals[i] @ j_g.T + j_r @ self.motion_covs[f] @ j_r.T
            out[f] = 0.5 * (cov + cov.T)
        return out

    def summary(self) -> dict:
        """Keyframes and loop closures, for the run's events and summary."""
        out = {"keyframes": len(self.frames)}
        if self.closer is not None:
            out.update(self.closer.stats.summary())
        return out
