"""Scan-matching odometry: KISS-ICP on planar scans, with a covariance per increment.

Each horizontal scan becomes 3D points with z = 0 in the *base* frame (the planar laser
mount applied), so the registered poses and their increments are the base's. The
registration step is KISS-ICP's own (``KissICP``'s preprocessor, voxel hash map, adaptive
threshold and point-to-point ICP), driven here step by step rather than through
``KissICP.register_frame`` for three reasons:

- ``register_frame`` always starts ICP from its constant-velocity guess; here the wheel
  increment can be the initial guess instead (``initial_guess="wheels"``), or, from a gyro
  without wheels, the constant-velocity translation with the gyro's rotation
  (``initial_guess="gyro"``).
- Its deskewing normalises the per-point time stamps to [0, 1] (min to max) and moves every
  point to the *last* point's time by the whole previous frame increment, i.e. it assumes
  a sweep lasts one frame period and references the pose to the end of the sweep. A
  270 deg Hokuyo sweeps 18.75 of its 25 ms, and the filter wants poses at the scan stamp
  (the first beam): ``deskew="stamp"`` moves each beam by the wheel increment over its
  own time since the stamp (without a wheel increment the scan is not deskewed: the
  ICP's own last increment would feed its error back through the map).
  ``deskew="kiss"`` keeps KISS-ICP's behaviour for comparison.
- Its source is voxelised at 1.5 x the voxel size and the map at 0.5 x, tuned for 3D
  lidars with 10^5 points; a 1,081-beam planar scan wants denser sources (the factors are
  options, measured in ``scripts/bench/icp_tuning.py``).

The covariance of each increment is the inverse Gauss-Newton Hessian of point-to-line
residuals at the solution (registered points against lines fitted to their nearest
local-map points), scaled by the residual variance: along a featureless corridor the
lines all run along the axis, the Hessian loses that direction and the variance grows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pcslam.config import ScanMatchingConfig
from pcslam.features.deskew import deskew_by_increment
from pcslam.geometry.registration import (
    align_point_to_line,
    point_to_line_terms,
    residual_covariance,
    voxel_means,
)
from pcslam.geometry.se2 import compose, relative
from pcslam.types import Scan

_STATUS_OK = "ok"


@dataclass(frozen=True, eq=False)
class IcpIncrement:
    """One scan-matching increment.

    Attributes
    ----------
    delta : (3,) float — ``(dx, dy, dtheta)``, the base's motion since the previous scan,
        in the previous base frame (m, m, rad).
    cov : (3, 3) float — covariance of ``delta``.
    n_correspondences : int — registered points with a map line within the gate.
    rms : float, m — RMS point-to-line residual of those points (nan when none).
    inlier_fraction : float — ``n_correspondences`` over the registered points.
    status : str — ``"ok"``; ``"first"`` (no map yet); ``"too_few_points"`` (empty or
        almost empty scan); ``"too_few_correspondences"``. When not ok, ``delta`` is the
        initial guess (wheels or constant velocity) and ``cov`` is large.
    guess : (3,) float — the initial guess ICP started from.
    step_cov : (3, 3) float — the covariance of this one increment's error alone (see
        ``step_cov_scale``), for checking it against another estimate of the same step.
    retry_delta : (3,) float or None — after :meth:`IcpOdometry.replace_last`, this
        registration measured from the previous *registered* pose instead of the
        replaced one (what ``delta`` would have been without the replacement).
    """

    delta: np.ndarray
    cov: np.ndarray
    n_correspondences: int
    rms: float
    inlier_fraction: float
    status: str
    guess: np.ndarray
    step_cov: np.ndarray | None = None
    retry_delta: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status == _STATUS_OK


# --- planar helpers (4x4 <-> (x, y, theta), SE(2) exp/log) ---------------------------------


def _mat(pose) -> np.ndarray:
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    m = np.eye(4)
    m[0, 0], m[0, 1], m[1, 0], m[1, 1] = c, -s, s, c
    m[0, 3], m[1, 3] = x, y
    return m


def _vec(m: np.ndarray) -> np.ndarray:
    return np.array([m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])])


def _se2_log(pose) -> np.ndarray:
    """Twist ``(u, v, w)`` whose exponential is ``pose`` (constant-velocity motion)."""
    x, y, th = (float(v) for v in pose)
    if abs(th) < 1e-9:
        return np.array([x, y, th])
    a = math.sin(th) / th
    b = (1.0 - math.cos(th)) / th
    det = a * a + b * b
    return np.array([(a * x + b * y) / det, (-b * x + a * y) / det, th])


def _se2_exp_points(twist: np.ndarray, frac: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points ``pts`` (n, 2) mapped by ``exp(frac_i * twist)``, each by its own fraction."""
    u, v, w = twist
    th = frac * w
    small = np.abs(th) < 1e-9
    safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.0, (1.0 - np.cos(safe)) / safe)
    tx = frac * (a * u - b * v)
    ty = frac * (b * u + a * v)
    c, s = np.cos(th), np.sin(th)
    return np.column_stack([c * pts[:, 0] - s * pts[:, 1] + tx, s * pts[:, 0] + c * pts[:, 1] + ty])


#: The fewest correspondences of a registration a gated filter takes (``gated``).
GATED_MIN_CORRESPONDENCES = 4


class IcpOdometry:
    """KISS-ICP scan matching on a planar laser, one increment per scan.

    Parameters
    ----------
    cfg : ScanMatchingConfig — the scan matcher's settings
        (``experimental.scan_matching``, each described there).
    mount : (3,) float — the laser's planar pose ``(x, y, yaw)`` in the base frame.
    range_sigma : (2,) float — the laser's range noise ``(s0, s1)``, sigma ``s0 + s1 r``
        (``experimental.features.range_sigma``), for ``range_weighting``.
    filtered_guess : bool — the registered pose is a measurement of a filter that
        predicts with the same wheels itself (the wheel calibration in its state), which
        resolves ``follow_guess_sigma: auto`` (:meth:`ScanMatchingConfig.guess_sigma`).
    gated : bool — each increment is checked against an independent motion (the fused
        odometry's chi-square gate against the wheels): a registration of few
        correspondences is then used, down to :data:`GATED_MIN_CORRESPONDENCES`; in
        the cluttered rooms of sparse real logs few neighbourhoods are lines.

    Notes
    -----
    ``range_weighting`` weighs each point by its range noise relative to a point at the
    laser, ``(s0 + s1 r) / s0``: unweighted, a wall at the far end of a corridor claims
    as much as a near one. ``follow_guess_sigma``: where the increment's covariance
    leaves a direction that unsure, the registration's step along it comes from no wall
    but from the few points' lines scattering by degrees (along a plain corridor it lost
    much of the motion), so the registered pose keeps the guess's value there and the
    map is placed by the guess along it too. ``cov_scale``: the increments' errors are
    mostly the registration's error against the local map, which the next increment
    takes back, so over a second they add up to far less than independent per-step
    errors would; the factor is measured on the error summed over 40 scans
    (``scripts/bench/icp_tuning.py``), and ``step_cov_scale`` is one increment's own.
    """

    def __init__(
        self,
        cfg: ScanMatchingConfig,
        *,
        mount,
        range_sigma,
        filtered_guess: bool = False,
        gated: bool = False,
    ) -> None:
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP
        from kiss_icp.voxelization import voxel_down_sample

        self.registration = cfg.registration
        self.line_iterations = int(cfg.line_iterations)
        self.line_kernel = None if cfg.line_kernel is None else float(cfg.line_kernel)
        prior = cfg.line_prior_sigma
        self._line_prior = np.array([prior[0] ** -2, prior[0] ** -2, prior[1] ** -2])
        self.line_max_flatness = float(cfg.line_max_flatness)
        self.convergence = float(cfg.convergence)
        self.mount = np.asarray(mount, dtype=float).reshape(3)
        self.voxel_size = float(cfg.voxel_size)
        self.map_voxel = self.voxel_size * float(cfg.map_voxel_factor)
        self.source_voxel = self.voxel_size * float(cfg.source_voxel_factor)
        self.threshold = cfg.threshold
        self.deskew = cfg.deskew
        self.initial_guess = cfg.initial_guess
        self.normal_neighbours = int(cfg.normal_neighbours)
        self.wide_neighbours = int(cfg.wide_neighbours)
        self.wide_max_rms = float(cfg.wide_max_rms)
        self.range_weighting = bool(cfg.range_weighting)
        self.range_sigma = (float(range_sigma[0]), float(range_sigma[1]))
        self.source_means = bool(cfg.source_means)
        self.cov_neighbours = int(cfg.cov_neighbours)
        self.cov_tree_every = int(cfg.cov_tree_every)
        self.follow_guess_sigma = cfg.guess_sigma(filtered_guess)
        self.cov_stride = int(cfg.cov_stride)
        # A filter that gates each match against the wheels takes a weak one (its
        # covariance says how weak; a wrong one fails the gate): three DoF and one for
        # the residuals. A match that stands alone needs the configured support.
        self.min_correspondences = (
            GATED_MIN_CORRESPONDENCES if gated else int(cfg.min_correspondences)
        )
        self.cov_scale = float(cfg.cov_scale)
        self.step_cov_scale = float(cfg.step_cov_scale)
        self.sigma_floor = float(cfg.sigma_floor)
        failed = cfg.failed_sigma
        self.failed_cov = np.diag([failed[0] ** 2, failed[0] ** 2, failed[1] ** 2]).astype(float)
        kiss = KISSConfig()
        kiss.data.max_range = float(cfg.max_range)
        kiss.data.min_range = float(cfg.min_range)
        kiss.data.deskew = cfg.deskew == "kiss"
        kiss.mapping.voxel_size = self.voxel_size
        kiss.mapping.max_points_per_voxel = int(cfg.max_points_per_voxel)
        kiss.registration.max_num_iterations = int(cfg.max_iterations)
        kiss.registration.convergence_criterion = float(cfg.convergence)
        kiss.registration.max_num_threads = int(cfg.threads)
        threshold = None if cfg.threshold is None else float(cfg.threshold)
        kiss.adaptive_threshold.fixed_threshold = threshold
        kiss.adaptive_threshold.initial_threshold = float(cfg.initial_threshold)
        kiss.adaptive_threshold.min_motion_th = float(cfg.min_motion_th)
        # KissICP holds the stages (preprocessor, registration, map, threshold); step()
        # runs its register_frame sequence with a choice of initial guess.
        self._kiss = KissICP(kiss)
        self._voxel_down_sample = voxel_down_sample
        self.reset()

    def reset(self) -> None:
        """Forget the map and the motion: the next scan starts a new odometry."""
        self._kiss.local_map.clear()
        self.pose = np.zeros(3)
        self._prev_pose = self.pose
        self._registered: np.ndarray | None = None
        self.last_delta = np.zeros(3)
        self._last_stamp: float | None = None
        self._last_dt: float | None = None
        self._tree = None
        self._tree_age = 0
        self._map_xy = np.zeros((0, 2))

    @property
    def local_map_points(self) -> np.ndarray:
        """(m, 3) float, m — the local map in the odometry frame (z = 0)."""
        return self._kiss.local_map.point_cloud()

    # -------------------------------------------------------------------------------------

    def scan_points(self, scan: Scan) -> tuple[np.ndarray, np.ndarray]:
        """Valid echoes in the base frame and their time since the scan stamp.

        Returns
        -------
        points : (k, 2) float, m
        tau : (k,) float, s
        """
        ok = scan.valid
        r = scan.ranges[ok].astype(float)
        a = scan.angles[ok]
        c, s = math.cos(self.mount[2]), math.sin(self.mount[2])
        px, py = r * np.cos(a), r * np.sin(a)
        pts = np.column_stack([c * px - s * py + self.mount[0], s * px + c * py + self.mount[1]])
        tau = scan.time_increment * np.flatnonzero(ok)
        return pts, tau

    def step(self, scan: Scan, wheel_increment=None, span: int = 1) -> IcpIncrement:
        """Register ``scan`` against the local map and return the base increment.

        Parameters
        ----------
        scan : Scan — a horizontal scan (``bearings``, if set, mean it is deskewed
            already and this step does not deskew again).
        wheel_increment : (3,) float or None — the wheel odometry increment since the
            previous scan (previous base frame), the initial guess when
            ``initial_guess="wheels"``.
        span : int — the frames since the previous registered scan
            (``experimental.slam.schedule.step_period``); they age the map's k-d tree
            (``cov_tree_every``).

        Returns
        -------
        IcpIncrement — never raises on a bad scan; such increments are flagged not ok.
        """
        guess, wheel, dt, first = self._guess(scan, wheel_increment)
        frame = self._frame(scan, wheel, dt)
        if frame.shape[0] < self.min_correspondences:
            return self._failed(guess, "too_few_points")
        kiss = self._kiss
        map_pts = self._voxel_down_sample(frame, self.map_voxel)
        if self.source_means:
            source = voxel_means(frame, self.source_voxel)
        else:
            source = self._voxel_down_sample(map_pts, self.source_voxel)
        if first or kiss.local_map.empty():
            kiss.local_map.update(map_pts, _mat(self.pose))
            self.last_delta = np.zeros(3)
            return IcpIncrement(
                delta=np.zeros(3),
                cov=self.failed_cov.copy(),
                n_correspondences=0,
                rms=float("nan"),
                inlier_fraction=0.0,
                status="first",
                guess=np.asarray(guess, float).copy(),
                step_cov=self.failed_cov.copy(),
            )

        sigma = kiss.adaptive_threshold.get_threshold()
        start = compose(self.pose, guess)
        self._refresh_tree(span)
        new_pose = self._register(source, start, sigma)
        cov_body, n_corr, rms = self._covariance(source[:, :2], new_pose, 3.0 * sigma)
        if n_corr < self.min_correspondences:
            failed = self._failed(guess, "too_few_correspondences", n_corr, rms, source.shape[0])
            # The scan still enters the map, where the guess puts it: kept out, the map
            # would stay behind a robot that moves on, and every later scan fail as well.
            kiss.local_map.update(map_pts, _mat(self.pose))
            return failed
        if self.follow_guess_sigma > 0.0:
            new_pose = _follow_guess(
                start, new_pose, self.cov_scale * cov_body, self.follow_guess_sigma
            )
        kiss.adaptive_threshold.update_model_deviation(np.linalg.inv(_mat(start)) @ _mat(new_pose))
        kiss.local_map.update(map_pts, _mat(new_pose))
        return self._accept(new_pose, cov_body, n_corr, rms, source.shape[0], guess)

    def _guess(self, scan: Scan, wheel_increment):
        """The scan's time since the last (``dt``), the registration's initial guess (the
        wheels' increment or the constant-velocity one), the wheels' increment (or None)
        and whether this is the first scan; the scan's stamp becomes the last."""
        dt = None if self._last_stamp is None else float(scan.stamp) - self._last_stamp
        if dt is None or dt <= 0.0:
            dt = float(scan.scan_time) if scan.scan_time > 0 else 1.0
        cv = self.last_delta
        if self._last_dt and self._last_dt > 0 and abs(dt - self._last_dt) > 1e-9:
            cv = _se2_scale(cv, dt / self._last_dt)
        wheel = None if wheel_increment is None else np.asarray(wheel_increment, float).ravel()
        guess = wheel if (wheel is not None and self.initial_guess == "wheels") else cv
        if wheel is not None and self.initial_guess == "gyro":
            # The gyro knows the turn, not the travel: the last motion's translation.
            guess = np.array([cv[0], cv[1], wheel[2]])
        first = self._last_stamp is None
        self._last_stamp = float(scan.stamp)
        self._last_dt = dt
        return guess, wheel, dt, first

    def _frame(self, scan: Scan, wheel, dt: float) -> np.ndarray:
        """The scan's points (n, 3) in the base frame, deskewed and preprocessed."""
        # Deskewing by the ICP's own previous increment feeds its error back through the
        # map along weakly constrained directions (measured in the office: 1 m over 6.5 m
        # at a 0.3 m kernel); only an independent motion (the wheels) deskews.
        if self.deskew == "stamp" and wheel is not None and scan.bearings is None:
            scan = deskew_by_increment(scan, wheel, dt, self.mount)
        pts, tau = self.scan_points(scan)
        frame = np.column_stack([pts, np.zeros(pts.shape[0])])
        kiss = self._kiss
        if self.deskew == "kiss" and frame.shape[0]:
            return kiss.preprocessor.preprocess(frame, tau, _mat(self.last_delta))
        return kiss.preprocessor.preprocess(frame, np.empty(0), np.eye(4))

    def _register(self, source: np.ndarray, start: np.ndarray, sigma: float) -> np.ndarray:
        """The scan's pose in the map frame, registered from ``start`` within ``3 sigma``."""
        if self.registration == "point_to_line":
            kernel = sigma if self.line_kernel is None else self.line_kernel
            return self._align_lines(source[:, :2], start, 3.0 * sigma, kernel)
        new = self._kiss.registration.align_points_to_map(
            points=source,
            voxel_map=self._kiss.local_map,
            initial_guess=_mat(start),
            max_correspondance_distance=3.0 * sigma,
            kernel=sigma,
        )
        # Planar by construction: drop the numerical roll, pitch and z of the 6-DoF ICP.
        return _vec(new)

    def _accept(self, new_pose, cov_body, n_corr: int, rms: float, n_source: int, guess):
        """The registered increment to ``new_pose`` (now the scan matcher's pose), with
        its covariance moved from the new pose's body frame onto the increment."""
        delta = relative(self.pose, new_pose)
        retry = None if self._registered is None else relative(self._registered, new_pose)
        self._registered = None
        self._prev_pose = self.pose
        self.pose = new_pose
        self.last_delta = delta
        # delta (+) e for a small body-frame error e of the new pose.
        c, s = math.cos(delta[2]), math.sin(delta[2])
        j = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        raw = j @ cov_body @ j.T
        raw = 0.5 * (raw + raw.T)
        return IcpIncrement(
            delta=delta,
            cov=_cap(self.cov_scale * raw, self.failed_cov),
            n_correspondences=n_corr,
            rms=rms,
            inlier_fraction=n_corr / max(n_source, 1),
            status=_STATUS_OK,
            guess=np.asarray(guess, float).copy(),
            step_cov=_cap(self.step_cov_scale * raw, self.failed_cov),
            retry_delta=retry,
        )

    def replace_last(self, delta) -> None:
        """Take ``delta`` (e.g. the wheels') as the last scan's increment instead of the
        registered one, when the caller rejected the match.

        The next increment is then measured from where the caller believes the robot is.
        Kept at the rejected registration, it would carry that registration's error
        back (its error against the map, minus the last one's): the caller, having
        dropped the first half, would take in the second alone.
        """
        delta = np.asarray(delta, dtype=float).reshape(3)
        self._registered = self.pose
        self.pose = compose(self._prev_pose, delta)
        self.last_delta = delta.copy()

    # -------------------------------------------------------------------------------------

    def _failed(self, guess, status, n_corr=0, rms=float("nan"), n_source=0) -> IcpIncrement:
        # No usable registration: dead-reckon the odometry with the guess, keep the map.
        guess = np.asarray(guess, float).copy()
        self._registered = None
        self._prev_pose = self.pose
        self.pose = compose(self.pose, guess)
        self.last_delta = guess
        return IcpIncrement(
            delta=guess.copy(),
            cov=self.failed_cov.copy(),
            n_correspondences=int(n_corr),
            rms=float(rms),
            inlier_fraction=n_corr / max(n_source, 1),
            status=status,
            guess=guess,
            step_cov=self.failed_cov.copy(),
        )

    def _refresh_tree(self, span: int = 1) -> None:
        # The map grows by a few points per frame: a tree a few frames old finds the
        # same lines for all but the newest points, at a fraction of the cost of a
        # rebuild. Its age is counted in frames, not registrations: counted in
        # registrations, at experimental.slam.schedule.step_every 4 a tree was up to 20
        # frames (0.5 s) old, and the scan matcher alone chained many times the error it
        # makes with a tree rebuilt at every registration.
        if self._tree is None or self._tree_age >= self.cov_tree_every:
            self._map_xy = np.ascontiguousarray(self._kiss.local_map.point_cloud()[:, :2])
            self._tree = cKDTree(self._map_xy, balanced_tree=False, compact_nodes=False)
            self._tree_age = 0
        self._tree_age += max(int(span), 1)

    def _scale(self, source: np.ndarray) -> np.ndarray | None:
        """Relative range noise of base-frame points (None: unweighted)."""
        if not self.range_weighting or self.range_sigma[0] <= 0.0:
            return None
        r = np.hypot(source[:, 0] - self.mount[0], source[:, 1] - self.mount[1])
        return 1.0 + (self.range_sigma[1] / self.range_sigma[0]) * r

    def _lines(self, source: np.ndarray, pose: np.ndarray, gate: float, k: int):
        """Point-to-line terms of ``source`` at ``pose`` against the local map (see
        :func:`pcslam.geometry.registration.point_to_line_terms`). Line neighbours may
        lie beyond a tight correspondence gate (map points are a map voxel apart); the
        nearest one must be within it."""
        return point_to_line_terms(
            source,
            pose,
            self._map_xy,
            self._tree,
            gate=gate,
            k=k,
            radius=max(gate, 3.0 * self.voxel_size),
            max_flatness=self.line_max_flatness,
            scale=self._scale(source),
            # A sparse scanner's map has fewer points within reach than a line fit for
            # the covariance asks for: those there are fitted, down to a registration's.
            min_k=self.normal_neighbours,
        )

    def _align_lines(
        self, source: np.ndarray, start: np.ndarray, gate: float, kernel: float
    ) -> np.ndarray:
        """Point-to-line Gauss-Newton from ``start`` (the guess placed on the odometry).

        Point-to-point ICP against a map built from the same beam pattern is pulled
        towards "no motion" along a corridor (1.2 of 1.7 cm per scan measured on
        corridor_loop); point-to-line residuals carry no information along the walls, so
        the solution stays at the guess there and the covariance says so. A weak prior on
        the change from ``start`` (``line_prior_sigma``, far below any real constraint)
        keeps the steps bounded in such directions.

        Returns
        -------
        (3,) float — the registered pose in the odometry frame.
        """
        return align_point_to_line(
            source,
            start,
            self._map_xy,
            self._tree,
            gate=gate,
            kernel=kernel,
            iterations=self.line_iterations,
            k=self.normal_neighbours,
            radius=max(gate, 3.0 * self.voxel_size),
            max_flatness=self.line_max_flatness,
            wide_k=self.wide_neighbours,
            wide_rms=self.wide_max_rms,
            scale=self._scale(source),
            prior_information=self._line_prior,
            prior_variance=max(self.sigma_floor, 0.01) ** 2,
            convergence=self.convergence,
        )

    def _covariance(self, source: np.ndarray, pose: np.ndarray, gate: float):
        """Body-frame covariance of ``pose`` from point-to-line residuals at the solution.

        Parameters
        ----------
        source : (n, 2) float, m — registered points in the base frame.
        pose : (3,) float — their solved pose in the map frame.
        gate : float, m — correspondence distance.

        Returns
        -------
        cov : (3, 3) float; n : int correspondences; rms : float, m
        """
        # Lines fitted to wider neighbourhoods than the registration's: a few points'
        # normals scatter by several degrees, and along a corridor that scatter alone
        # would claim information along the walls that no wall gives.
        stride = self.cov_stride
        jac, resid = self._lines(source[::stride], pose, gate, self.cov_neighbours)
        n = int(resid.size) * stride
        cov, rms = residual_covariance(jac, resid, self.sigma_floor)
        if cov is None:
            return self.failed_cov.copy(), n, rms
        # Unscaled: the scales (and the cap at a failed match's) are applied by step().
        return cov / stride, n, rms


def _follow_guess(start, pose, cov, sigma: float) -> np.ndarray:
    """``pose`` with its change from ``start`` kept only along the directions ``cov``
    constrains (standard deviation at most ``sigma``; m and rad alike)."""
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    use = v[:, w <= sigma * sigma]
    if use.shape[1] == 3:
        return pose
    change = relative(start, pose)
    return compose(start, use @ (use.T @ change))


def _se2_scale(delta, f: float) -> np.ndarray:
    """The constant-velocity increment over ``f`` times the time of ``delta``."""
    return _exp_pose(_se2_log(delta) * f)


def _exp_pose(twist) -> np.ndarray:
    xy = _se2_exp_points(np.asarray(twist, float), np.ones(1), np.zeros((1, 2)))[0]
    return np.array([xy[0], xy[1], math.remainder(float(twist[2]), 2 * math.pi)])


def _cap(cov: np.ndarray, cap: np.ndarray) -> np.ndarray:
    """Scale down directions of ``cov`` whose variance exceeds the diagonal ``cap``."""
    d = np.sqrt(np.diag(cov))
    lim = np.sqrt(np.diag(cap))
    f = np.minimum(1.0, lim / np.maximum(d, 1e-300))
    return cov * np.outer(f, f)
