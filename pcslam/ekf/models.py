"""Motion and measurement models of the planar EKF-SLAM, with their Jacobians.

Conventions (shared with :mod:`pcslam.features`):

- The robot pose is ``(x, y, theta)`` in the world (m, m, rad). A sensor sits at a fixed
  ``mount = (mx, my, mphi)`` in the robot frame; its pose is ``robot ⊕ mount``.
- **Lines** are stored in the world in Hessian normal form ``(rho, alpha)``: the points
  ``p`` with ``p · (cos alpha, sin alpha) = rho``, ``rho >= 0``, ``alpha`` in (-pi, pi].
  They are observed in the sensor frame as ``(rho_s, alpha_s)`` with ``rho_s >= 0``.
- **Points** (round pillars) are stored as their centre ``(x, y)`` and observed as
  ``(range, bearing)`` from the sensor origin, bearing measured from the sensor's x axis.

Every measurement model offers ``h``, ``jacobians``, ``linearize`` (both at once),
``inverse`` (observation -> landmark, for augmenting), ``inverse_jacobians``,
``residual`` (difference with the angle wrapped) and ``canonical`` (bring a state block
back to its conventional range after an update).
"""

from __future__ import annotations

import math

import numpy as np

from pcslam.geometry.se2 import adjoint, inverse, wrap_angle, wrap_scalar

__all__ = [
    "LineModel",
    "MeasurementModel",
    "OdometryFrameModel",
    "PointModel",
    "motion",
    "motion_jacobians",
    "motion_noise",
    "sensor_pose",
]


# --------------------------------------------------------------------------- motion


def motion(pose, u) -> np.ndarray:
    """Apply an odometry increment: ``pose ⊕ u``.

    Parameters
    ----------
    pose : (3,) float, (m, m, rad)
        Robot pose in the world.
    u : (3,) float, (m, m, rad)
        Increment ``(dx, dy, dtheta)`` in the robot frame at ``pose``.

    Returns
    -------
    (3,) float, the new pose, theta wrapped to (-pi, pi].
    """
    # Scalar arithmetic: this runs once per frame in the filter loop; it equals
    # ``pcslam.geometry.se2.compose(pose, u)`` (tested).
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    dx, dy = float(u[0]), float(u[1])
    c, s = math.cos(th), math.sin(th)
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy, wrap_scalar(th + float(u[2]))])


def motion_jacobians(pose, u) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of :func:`motion` with respect to the pose and the increment.

    Returns
    -------
    F_x : (3, 3) float
        ``d(pose ⊕ u) / d pose``.
    F_u : (3, 3) float
        ``d(pose ⊕ u) / d u``: the rotation of the increment into the world.
    """
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = float(u[0]), float(u[1])
    f_x = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    f_u = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return f_x, f_u


def compound(u1, q1, u2, q2) -> tuple[np.ndarray, np.ndarray]:
    """Two successive increments as one: ``u1 ⊕ u2`` and its covariance
    ``F_x Q1 F_xᵀ + F_u Q2 F_uᵀ`` (independent errors; both in their own start frames)."""
    f_x, f_u = motion_jacobians(u1, u2)
    return motion(u1, u2), f_x @ q1 @ f_x.T + f_u @ q2 @ f_u.T


#: Across-track sigma of a differential drive's increment, m, on top of its heading's
#: share (:func:`motion_noise` without ``side_slip``): 1 um keeps ``Q`` positive definite
#: at a standstill.
LATERAL_FLOOR = 1e-6


def motion_noise(
    u,
    alpha_trans: float,
    alpha_rot: float,
    alpha_trans_rot: float,
    floor: float,
    floor_rot: float | None = None,
    heading_slip: tuple[float, float] = (0.0, 0.0),
    along_slip: tuple[float, float] = (0.0, 0.0),
    side_slip: bool = True,
    heading_var: float | None = None,
) -> np.ndarray:
    """Covariance of an odometry increment, in the robot frame at the start of the step.

    The classic odometry error model with standard deviations that grow linearly with the
    motion of the step (``d = |(dx, dy)|``, ``dtheta`` the turn)::

        sigma_xy    = alpha_trans * d + floor                          (m, each axis)
        sigma_theta = alpha_rot * |dtheta| + alpha_trans_rot * d + floor_rot (rad)

    ``heading_slip = (k_d, k_theta)`` adds the wheels' slip as a random walk in heading,
    variance ``k_d d + k_theta |dtheta|`` (rad²): unlike the linear sigmas it adds up the
    same however the motion is cut into steps (four frames compounded give a step's
    variance), as a differential drive's slip does (each wheel's slip variance grows with
    its travel: ``k = 2 slip_sigma² / track²``). ``along_slip = (k_d, k_theta)`` is the
    same walk along the track (m², the robot's ``x`` only), the wheels' common slip:
    ``track² / 4`` times the heading's.

    ``x`` and ``y`` get the same sigma (isotropic in the plane) and errors are independent.
    The floor keeps ``Q`` positive definite when the robot stands still. Map into the
    world with ``F_u`` of :func:`motion_jacobians`: ``F_u Q F_uᵀ``.

    Without ``side_slip`` the increment is a differential drive's, whose wheels slip only
    along their rolling direction: across the track (``y``) its error is the heading's
    slip at half the step's travel (the midpoint integration of the wheels), variance
    ``(d / 2)² var_theta``, plus :data:`LATERAL_FLOOR`. The classic ``sigma_xy`` there
    (40 Hz frames at 0.7 m/s: 0.12 mm a frame) is sixteen times that: noise the wheels
    do not have, which kept the filter's position under-confident across the track.

    ``heading_var`` (rad²), when given, is the heading's variance of an increment whose
    heading a gyro measured (gyrodometry, :mod:`pcslam.datasets.gyro`): it replaces the
    wheels' heading model (``alpha_rot``, ``alpha_trans_rot``, ``heading_slip``), the
    heading floor still added; the translation keeps the wheels' model, and across the
    track (without ``side_slip``) the gyro's heading error at half the step's travel.

    Parameters
    ----------
    u : (3,) float, (m, m, rad)
    alpha_trans : float, m/m
    alpha_rot : float, rad/rad
    alpha_trans_rot : float, rad/m
    floor : float, m and rad — ``floor_rot`` (rad), when given, is the heading's.
    heading_slip : (float, float), rad²/m and rad²/rad
    along_slip : (float, float), m²/m and m²/rad
    side_slip : bool — the classic isotropic sigma across the track (True) or a
        differential drive's (False).
    heading_var : float or None, rad² — a gyro's heading variance over the increment.

    Returns
    -------
    Q : (3, 3) float, diagonal, (m², m², rad²)
    """
    d = math.hypot(float(u[0]), float(u[1]))
    s_xy = alpha_trans * d + floor
    floor_th = floor if floor_rot is None else floor_rot
    if heading_var is None:
        s_th = alpha_rot * abs(float(u[2])) + alpha_trans_rot * d + floor_th
        k_d, k_th = heading_slip
        var_th = s_th * s_th + float(k_d) * d + float(k_th) * abs(float(u[2]))
    else:
        var_th = float(heading_var) + floor_th * floor_th
    a_d, a_th = along_slip
    var_x = s_xy * s_xy + float(a_d) * d + float(a_th) * abs(float(u[2]))
    if side_slip:
        var_y = s_xy * s_xy
    else:
        var_y = 0.25 * d * d * var_th + LATERAL_FLOOR * LATERAL_FLOOR
    return np.diag([var_x, var_y, var_th])


# --------------------------------------------------------------------------- sensors


def sensor_pose(robot, mount) -> tuple[float, float, float, np.ndarray]:
    """Sensor pose ``robot ⊕ mount`` and its Jacobian with respect to the robot pose.

    Returns
    -------
    xs, ys, ths : float, (m, m, rad); ``ths`` is not wrapped (callers wrap their output).
    J : (3, 3) float, ``d(xs, ys, ths) / d(x, y, theta)``.
    """
    xs, ys, ths, ox, oy = _sensor(robot, mount)
    return xs, ys, ths, np.array([[1.0, 0.0, -oy], [0.0, 1.0, ox], [0.0, 0.0, 1.0]])


def _sensors(robots, mount):
    """:func:`_sensor` for ``(n, 3)`` robot poses: arrays ``xs, ys, ths, ox, oy``."""
    robots = np.asarray(robots, dtype=float).reshape(-1, 3)
    mx, my, mphi = mount
    c, s = np.cos(robots[:, 2]), np.sin(robots[:, 2])
    ox, oy = c * mx - s * my, s * mx + c * my
    return robots[:, 0] + ox, robots[:, 1] + oy, robots[:, 2] + mphi, ox, oy


def _sensor(robot, mount) -> tuple[float, float, float, float, float]:
    """Sensor pose and the mount offset ``(ox, oy)`` rotated into the world.

    ``d(xs, ys, ths)/d(x, y, theta) = [[1, 0, -oy], [0, 1, ox], [0, 0, 1]]``, so a Jacobian
    ``A`` w.r.t. the sensor pose becomes ``A[:, 2] += -oy A[:, 0] + ox A[:, 1]`` w.r.t. the
    robot pose, without a matrix product.
    """
    x, y, th = float(robot[0]), float(robot[1]), float(robot[2])
    mx, my, mphi = mount
    c, s = math.cos(th), math.sin(th)
    ox, oy = c * mx - s * my, s * mx + c * my
    return x + ox, y + oy, th + mphi, ox, oy


class MeasurementModel:
    """Base of the measurement models: a landmark kind, its dim and the sensor mount.

    Parameters
    ----------
    mount : (3,) float, (m, m, rad)
        Sensor pose in the robot frame.
    """

    kind: str = ""
    dim: int = 2

    def __init__(self, mount=(0.0, 0.0, 0.0)) -> None:
        mount = tuple(float(v) for v in mount)
        if len(mount) != 3:
            raise ValueError(f"mount must be (mx, my, mphi), got {mount!r}")
        self.mount = mount

    def linearize(self, robot, lm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Predicted observation and Jacobians: ``(z_hat (m,), H_r (m, 3), H_l (m, m))``."""
        raise NotImplementedError

    def inverse_linearize(self, robot, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Landmark from an observation and Jacobians: ``(lm (m,), G_r (m, 3), G_z (m, m))``."""
        raise NotImplementedError

    def linearize_many(self, robot, lms) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`linearize` for ``(C, m)`` landmarks at once:
        ``(z_hat (C, m), H_r (C, m, 3), H_l (C, m, m))``."""
        out = [self.linearize(robot, lm) for lm in np.asarray(lms, dtype=float)]
        m = self.dim
        if not out:
            return np.zeros((0, m)), np.zeros((0, m, 3)), np.zeros((0, m, m))
        return tuple(np.array(part) for part in zip(*out, strict=True))

    def sensor_jacobian(self, z) -> np.ndarray:
        """``(m, 3)``: how observation ``z`` changes when the sensor that made it sits at
        ``S ⊕ δ`` instead of ``S`` (``δ`` a small pose in the sensor's own frame), the
        landmark fixed. What a deskew error does to an observation (see
        :func:`pcslam.features.deskew.deskew_offset_jacobian`)."""
        raise NotImplementedError

    def residual_many(self, z, z_hat) -> np.ndarray:
        """:meth:`residual` of one observation ``z`` against ``(C, m)`` predictions."""
        return np.array([self.residual(z, zh) for zh in np.asarray(z_hat, dtype=float)])

    def linearize_pairs(self, robots, lms) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`linearize` for ``(n, 3)`` robot poses, each with its own landmark of
        ``(n, m)``: ``(z_hat (n, m), H_r (n, m, 3), H_l (n, m, m))``."""
        out = [self.linearize(r, lm) for r, lm in zip(robots, lms, strict=True)]
        m = self.dim
        if not out:
            return np.zeros((0, m)), np.zeros((0, m, 3)), np.zeros((0, m, m))
        return tuple(np.array(part) for part in zip(*out, strict=True))

    def residual_pairs(self, z, z_hat) -> np.ndarray:
        """:meth:`residual` row by row of ``(n, m)`` observations and predictions."""
        return np.array([self.residual(a, b) for a, b in zip(z, z_hat, strict=True)])

    def h(self, robot, lm) -> np.ndarray:
        """Predicted observation ``z_hat``, shape ``(m,)``, of landmark ``lm`` from ``robot``."""
        return self.linearize(robot, lm)[0]

    def jacobians(self, robot, lm) -> tuple[np.ndarray, np.ndarray]:
        """``(H_r (m, 3), H_l (m, m))``: derivatives of :meth:`h` w.r.t. robot and landmark."""
        _, h_r, h_l = self.linearize(robot, lm)
        return h_r, h_l

    def inverse(self, robot, z) -> np.ndarray:
        """World landmark ``(m,)`` that would produce observation ``z`` from ``robot``."""
        return self.inverse_linearize(robot, z)[0]

    def inverse_jacobians(self, robot, z) -> tuple[np.ndarray, np.ndarray]:
        """``(G_r (m, 3), G_z (m, m))``: derivatives of :meth:`inverse` w.r.t. robot and z."""
        _, g_r, g_z = self.inverse_linearize(robot, z)
        return g_r, g_z

    def residual(self, a, b) -> np.ndarray:
        """``a - b`` with the angle component wrapped to (-pi, pi]; shape ``(m,)``."""
        raise NotImplementedError

    def landmark_residual(self, a, b) -> np.ndarray:
        """Difference of two landmarks (world representation), shape ``(m,)``."""
        return np.asarray(a, dtype=float) - np.asarray(b, dtype=float)

    def facing(self, robot, lms) -> np.ndarray:
        """Whether the sensor at ``robot`` can see each of the world landmarks ``(C, m)``
        at all, bool ``(C,)``: association leaves out those it cannot. All of them, but
        for the sided lines of :class:`LineModel`."""
        return np.ones(np.asarray(lms, dtype=float).reshape(-1, self.dim).shape[0], bool)

    def canonical(self, lm) -> tuple[np.ndarray, np.ndarray | None]:
        """Bring a landmark back to its conventional range.

        Returns
        -------
        lm : (m,) float
        J : (m, m) float or None
            Jacobian of the change (None: identity), to apply to the covariance rows.
        """
        return np.asarray(lm, dtype=float), None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(mount={self.mount})"


class LineModel(MeasurementModel):
    """Wall lines: world ``(rho, alpha)`` observed as sensor-frame ``(rho_s, alpha_s)``.

    With the sensor pose ``(xs, ys, ths)``::

        rho_s   = rho - (xs cos alpha + ys sin alpha)
        alpha_s = alpha - ths

    and when ``rho_s < 0`` (the sensor is on the other side of the line than the world
    origin) the observation is flipped to ``(-rho_s, alpha_s + pi)``, which negates the
    ``rho`` row of the Jacobians. Units: m and rad.

    A line enters the map with its normal pointing away from the sensor that saw it
    (``rho_s > 0``), so the flip means the sensor is behind the line it saw first. A
    wall is opaque: what a scan sees from its other side is its other face, a landmark
    of its own (the office's 15 cm wall: two lines 15 cm apart, which a gate wide enough
    after a long unseen stretch took for one). With ``sided``
    (``experimental.slam.association.line_sides``), :meth:`facing` says so and
    association leaves such lines out.

    Parameters
    ----------
    mount : (3,) float — the sensor pose in the robot frame.
    sided : bool — a line is seen only from the side it entered the map from.
    """

    kind = "line"
    dim = 2

    def __init__(self, mount=(0.0, 0.0, 0.0), sided: bool = True) -> None:
        super().__init__(mount)
        self.sided = bool(sided)

    def signed_rho(self, robot, lms) -> np.ndarray:
        """``rho_s`` of world lines ``lms (C, 2)`` from the sensor at ``robot`` before the
        flip, ``(C,)`` m: positive in front of a line, where it entered the map from."""
        xs, ys = _sensor(robot, self.mount)[:2]
        return _line_offsets(xs, ys, lms)[0]

    def facing(self, robot, lms):
        if not self.sided:
            return np.ones(np.asarray(lms, dtype=float).reshape(-1, 2).shape[0], bool)
        return self.signed_rho(robot, lms) > 0.0

    def linearize(self, robot, lm):
        xs, ys, ths, ox, oy = _sensor(robot, self.mount)
        rw, aw = float(lm[0]), float(lm[1])
        c, s = math.cos(aw), math.sin(aw)
        rho = rw - (xs * c + ys * s)
        alpha = aw - ths
        sign = 1.0
        if rho < 0.0:
            rho, alpha, sign = -rho, alpha + math.pi, -1.0
        # d rho/d(xs, ys, ths) = (-c, -s, 0), d alpha/d(...) = (0, 0, -1), chained to the robot.
        h_r = np.array([[-sign * c, -sign * s, sign * (c * oy - s * ox)], [0.0, 0.0, -1.0]])
        h_l = np.array([[sign, sign * (xs * s - ys * c)], [0.0, 1.0]])
        return np.array([rho, wrap_scalar(alpha)]), h_r, h_l

    def linearize_many(self, robot, lms):
        return _line_terms(*_sensor(robot, self.mount), lms)

    def residual_many(self, z, z_hat):
        return _line_residuals(float(z[0]), float(z[1]), z_hat)

    def linearize_pairs(self, robots, lms):
        return _line_terms(*_sensors(robots, self.mount), lms)

    def residual_pairs(self, z, z_hat):
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        return _line_residuals(z[:, 0], z[:, 1], z_hat)

    def inverse_linearize(self, robot, z):
        xs, ys, ths, ox, oy = _sensor(robot, self.mount)
        rho_s, alpha_s = float(z[0]), float(z[1])
        aw = alpha_s + ths
        c, s = math.cos(aw), math.sin(aw)
        rw = rho_s + xs * c + ys * s
        t = -xs * s + ys * c  # d rho_w / d alpha_w
        # World lines keep a signed rho: forcing rho >= 0 would make the state jump by pi
        # in alpha whenever a line passes near the world origin, which the linearised
        # update cannot follow (it broke the covariance). Both signs are the same line.
        g_r = np.array([[c, s, t - c * oy + s * ox], [0.0, 0.0, 1.0]])
        g_z = np.array([[1.0, t], [0.0, 1.0]])
        return np.array([rw, wrap_scalar(aw)]), g_r, g_z

    def sensor_jacobian(self, z):
        # rho_s' = rho_s - (dx cos alpha_s + dy sin alpha_s), alpha_s' = alpha_s - dtheta.
        c, s = math.cos(float(z[1])), math.sin(float(z[1]))
        return np.array([[-c, -s, 0.0], [0.0, 0.0, -1.0]])

    def residual(self, a, b):
        """``a - b`` for lines, angle wrapped.

        When the normals differ by more than pi/2 the two are the same line in opposite
        charts (a line through or near the sensor or origin), so ``a`` is compared in its
        flipped form ``(-rho, alpha + pi)``: the residual stays small and continuous across
        the flip instead of jumping by pi.
        """
        d_alpha = wrap_scalar(float(a[1]) - float(b[1]))
        if abs(d_alpha) <= 0.5 * math.pi:
            return np.array([float(a[0]) - float(b[0]), d_alpha])
        return np.array(
            [-float(a[0]) - float(b[0]), wrap_scalar(float(a[1]) + math.pi - float(b[1]))]
        )

    def landmark_residual(self, a, b):
        # World lines use the same (rho, alpha) chart as observations.
        return self.residual(a, b)

    def canonical(self, lm):
        # Only the angle is wrapped; rho keeps its sign (see inverse_linearize).
        return np.array([float(lm[0]), wrap_scalar(float(lm[1]))]), None

    @staticmethod
    def hessian_form(lm, cov=None):
        """The line with ``rho >= 0`` (for output), and its covariance in that chart."""
        rho, alpha = float(lm[0]), float(lm[1])
        if rho >= 0.0:
            return np.array([rho, wrap_scalar(alpha)]), cov
        J = np.diag([-1.0, 1.0])
        return np.array([-rho, wrap_scalar(alpha + math.pi)]), (
            None if cov is None else J @ np.asarray(cov) @ J.T
        )


class PointModel(MeasurementModel):
    """Point landmarks (pillar centres) ``(x, y)`` observed as ``(range, bearing)``.

    With the sensor pose ``(xs, ys, ths)`` and ``(dx, dy) = (x - xs, y - ys)``::

        range   = sqrt(dx² + dy²)
        bearing = atan2(dy, dx) - ths        (wrapped)

    Units: m and rad. Singular at range 0 (a landmark at the sensor origin).
    """

    kind = "point"
    dim = 2

    def linearize(self, robot, lm):
        xs, ys, ths, ox, oy = _sensor(robot, self.mount)
        dx, dy = float(lm[0]) - xs, float(lm[1]) - ys
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        a, b, e, f = dx / r, dy / r, -dy / q, dx / q
        h_l = np.array([[a, b], [e, f]])
        # The sensor-pose Jacobian is [-h_l | (0, -1)]; chain the mount lever arm.
        h_r = np.array([[-a, -b, a * oy - b * ox], [-e, -f, e * oy - f * ox - 1.0]])
        z = np.array([r, wrap_scalar(math.atan2(dy, dx) - ths)])
        return z, h_r, h_l

    def linearize_many(self, robot, lms):
        return _point_terms(*_sensor(robot, self.mount), lms)

    def residual_many(self, z, z_hat):
        z_hat = np.asarray(z_hat, dtype=float).reshape(-1, 2)
        return np.column_stack([float(z[0]) - z_hat[:, 0], wrap_angle(float(z[1]) - z_hat[:, 1])])

    def linearize_pairs(self, robots, lms):
        return _point_terms(*_sensors(robots, self.mount), lms)

    def residual_pairs(self, z, z_hat):
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        z_hat = np.asarray(z_hat, dtype=float).reshape(-1, 2)
        return np.column_stack([z[:, 0] - z_hat[:, 0], wrap_angle(z[:, 1] - z_hat[:, 1])])

    def inverse_linearize(self, robot, z):
        xs, ys, ths, ox, oy = _sensor(robot, self.mount)
        r, b = float(z[0]), float(z[1])
        phi = ths + b
        c, s = math.cos(phi), math.sin(phi)
        g_r = np.array([[1.0, 0.0, -r * s - oy], [0.0, 1.0, r * c + ox]])
        g_z = np.array([[c, -r * s], [s, r * c]])
        return np.array([xs + r * c, ys + r * s]), g_r, g_z

    def sensor_jacobian(self, z):
        # The point p = r (cos b, sin b) seen from S ⊕ δ: p' = Rot(-dtheta) (p - (dx, dy)).
        r, b = float(z[0]), float(z[1])
        c, s = math.cos(b), math.sin(b)
        return np.array([[-c, -s, 0.0], [s / r, -c / r, -1.0]])

    def residual(self, a, b):
        return np.array([float(a[0]) - float(b[0]), wrap_scalar(float(a[1]) - float(b[1]))])


def _line_offsets(xs, ys, lms):
    """Signed ``rho - (xs cos alpha + ys sin alpha)`` of world lines ``lms`` (n, 2) from
    sensor positions (scalars or arrays of n), with the normals' ``cos`` and ``sin``."""
    lms = np.asarray(lms, dtype=float).reshape(-1, 2)
    c, s = np.cos(lms[:, 1]), np.sin(lms[:, 1])
    return lms[:, 0] - (xs * c + ys * s), c, s


def _line_terms(xs, ys, ths, ox, oy, lms):
    """Line predictions and Jacobians for landmarks ``lms`` (n, 2) from sensor poses
    (scalars: one pose for all; arrays of n: a pose each)."""
    lms = np.asarray(lms, dtype=float).reshape(-1, 2)
    rho, c, s = _line_offsets(xs, ys, lms)
    alpha = lms[:, 1] - ths
    sign = np.where(rho < 0.0, -1.0, 1.0)
    alpha = np.where(rho < 0.0, alpha + math.pi, alpha)
    rho = sign * rho
    n = lms.shape[0]
    h_r = np.zeros((n, 2, 3))
    h_r[:, 0, 0], h_r[:, 0, 1] = -sign * c, -sign * s
    h_r[:, 0, 2] = sign * (c * oy - s * ox)
    h_r[:, 1, 2] = -1.0
    h_l = np.zeros((n, 2, 2))
    h_l[:, 0, 0], h_l[:, 0, 1] = sign, sign * (xs * s - ys * c)
    h_l[:, 1, 1] = 1.0
    return np.column_stack([rho, wrap_angle(alpha)]), h_r, h_l


class OdometryFrameModel(MeasurementModel):
    """A scan matcher's pose in its own odometry frame, observed through that frame.

    The state block ``T = (tx, ty, tau)`` is the world frame's pose in the scan
    matcher's odometry frame, so the scan matcher's pose of the robot is ``T ⊕ robot``
    (the mount plays no part: the scan matcher gives the base's pose). ``T`` drifts as a
    random walk (the scan matcher's drift: :meth:`drift_jacobian`); each registration's
    own error against its local map is the observation noise. Units: m and rad.
    """

    kind = "odom_frame"
    dim = 3

    def linearize(self, robot, lm):
        # T ⊕ robot is the motion model's pose ⊕ increment, with its Jacobians.
        f_x, f_u = motion_jacobians(lm, robot)
        return motion(lm, robot), f_u, f_x

    def inverse_linearize(self, robot, z):
        # T = z ⊕ robot⁻¹, with d robot⁻¹ / d robot.
        x, y, th = float(robot[0]), float(robot[1]), float(robot[2])
        c, s = math.cos(th), math.sin(th)
        inv = inverse(robot)
        d_inv = np.array([[-c, -s, s * x - c * y], [s, -c, c * x + s * y], [0.0, 0.0, -1.0]])
        f_x, f_u = motion_jacobians(z, inv)
        return motion(z, inv), f_u @ d_inv, f_x

    def residual(self, a, b):
        d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        d[2] = wrap_scalar(float(d[2]))
        return d

    def landmark_residual(self, a, b):
        return self.residual(a, b)

    def canonical(self, lm):
        lm = np.array(lm, dtype=float)
        lm[2] = wrap_scalar(float(lm[2]))
        return lm, None

    @staticmethod
    def drift_jacobian(frame, robot) -> np.ndarray:
        """``d T' / d delta`` where ``T' = T ⊕ (robot ⊕ delta ⊖ robot)``: how an error
        ``delta`` of the scan matcher's increment, in the robot frame, moves ``T``."""
        return motion_jacobians(frame, robot)[1] @ adjoint(robot)


def _line_residuals(z0, z1, z_hat):
    """Line residuals ``z - z_hat`` (flipped chart where the normals disagree)."""
    z_hat = np.asarray(z_hat, dtype=float).reshape(-1, 2)
    d_alpha = wrap_angle(z1 - z_hat[:, 1])
    same = np.abs(d_alpha) <= 0.5 * math.pi
    flipped = wrap_angle(z1 + math.pi - z_hat[:, 1])
    return np.column_stack(
        [np.where(same, z0 - z_hat[:, 0], -z0 - z_hat[:, 0]), np.where(same, d_alpha, flipped)]
    )


def _point_terms(xs, ys, ths, ox, oy, lms):
    """Range-bearing predictions and Jacobians for points ``lms`` (n, 2) (see
    :func:`_line_terms` for the sensor poses)."""
    lms = np.asarray(lms, dtype=float).reshape(-1, 2)
    dx, dy = lms[:, 0] - xs, lms[:, 1] - ys
    q = dx * dx + dy * dy
    r = np.sqrt(q)
    a, b, e, f = dx / r, dy / r, -dy / q, dx / q
    h_l = np.stack([np.stack([a, b], -1), np.stack([e, f], -1)], axis=1)
    h_r = np.stack(
        [
            np.stack([-a, -b, a * oy - b * ox], -1),
            np.stack([-e, -f, e * oy - f * ox - 1.0], -1),
        ],
        axis=1,
    )
    return np.column_stack([r, wrap_angle(np.arctan2(dy, dx) - ths)]), h_r, h_l
