"""Landmark observations: what feature extraction hands to the EKF.

All observations are expressed in the frame of the data they came from: a 2D scan's sensor
frame for lines and points, the caller's frame for planes. They are frozen, and their
arrays are read-only so an observation cannot change after the filter has used it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PLANE_KINDS = ("wall", "floor", "ceiling")


def _frozen_array(a, shape: tuple[int, ...]) -> np.ndarray:
    out = np.array(a, dtype=float)
    if out.shape != shape:
        raise ValueError(f"expected an array of shape {shape}, got {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class LineObservation:
    """A straight wall segment seen in a 2D scan, as a line in Hessian normal form.

    The line holds the points ``p`` with ``p . (cos alpha, sin alpha) = rho``.

    Attributes
    ----------
    rho : float, m — distance of the line from the sensor, ``>= 0``.
    alpha : float, rad — direction of the line's normal, in (-pi, pi] (``wrap_angle``).
    cov : (2, 2) float — covariance over ``(rho, alpha)``, m^2, m rad, rad^2, propagated
        from the range noise of the readings through the least-squares fit.
    endpoints : (2, 2) float, m — the extreme inlier readings projected onto the line,
        rows ``(x, y)`` in scan order (increasing bearing).
    n_points : int — readings in the fit.
    """

    rho: float
    alpha: float
    cov: np.ndarray
    endpoints: np.ndarray
    n_points: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "rho", float(self.rho))
        object.__setattr__(self, "alpha", float(self.alpha))
        object.__setattr__(self, "cov", _frozen_array(self.cov, (2, 2)))
        object.__setattr__(self, "endpoints", _frozen_array(self.endpoints, (2, 2)))
        object.__setattr__(self, "n_points", int(self.n_points))

    @property
    def z(self) -> np.ndarray:
        """(2,) float — the measurement vector ``(rho, alpha)``."""
        return np.array([self.rho, self.alpha])

    @property
    def length(self) -> float:
        """Length of the observed segment, m."""
        return float(np.linalg.norm(self.endpoints[1] - self.endpoints[0]))


@dataclass(frozen=True, eq=False)
class PointObservation:
    """A round pillar seen in a 2D scan: range and bearing to the centre of its circle.

    Attributes
    ----------
    range : float, m — distance from the sensor to the circle centre.
    bearing : float, rad — direction of the centre in the sensor frame, in (-pi, pi].
    cov : (2, 2) float — covariance over ``(range, bearing)``, from the circle fit.
    radius : float, m — fitted radius.
    n_points : int — readings on the arc.
    """

    range: float
    bearing: float
    cov: np.ndarray
    radius: float
    n_points: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "range", float(self.range))
        object.__setattr__(self, "bearing", float(self.bearing))
        object.__setattr__(self, "cov", _frozen_array(self.cov, (2, 2)))
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "n_points", int(self.n_points))

    @property
    def z(self) -> np.ndarray:
        """(2,) float — the measurement vector ``(range, bearing)``."""
        return np.array([self.range, self.bearing])

    @property
    def xy(self) -> np.ndarray:
        """(2,) float, m — the circle centre in the sensor frame."""
        return self.range * np.array([np.cos(self.bearing), np.sin(self.bearing)])


def plane_tangent_basis(normal: np.ndarray) -> np.ndarray:
    """Two unit vectors spanning the plane orthogonal to ``normal``: the error coordinates.

    For a non-vertical normal (a wall) ``e1 = z x n / |z x n|`` is horizontal, so a small
    ``delta1`` is a turn of the wall about the vertical (``d alpha`` of its line), and
    ``e2 = n x e1`` tilts it. For a near-vertical normal (floor, ceiling) ``e1`` starts
    from ``x`` instead, so the basis never degenerates.

    Parameters
    ----------
    normal : (3,) float — unit normal.

    Returns
    -------
    (2, 3) float — rows ``e1``, ``e2``; ``(e1, e2, n)`` is right-handed and orthonormal.
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    # 0.5 (60 deg from vertical) keeps |z x n| well away from zero on this branch.
    ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.5 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(ref, n)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return np.vstack([e1, e2])


@dataclass(frozen=True, eq=False)
class PlaneObservation:
    """A plane fitted to 3D points: ``normal . p = d`` in the caller's frame.

    The normal points toward the side the points were seen from (into the room): ``+z``
    for a floor, ``-z`` for a ceiling, toward the viewpoint for a wall; ``d`` may
    therefore have either sign.

    Attributes
    ----------
    normal : (3,) float — unit normal.
    d : float, m — offset along the normal.
    cov : (3, 3) float — covariance over ``(delta1, delta2, d)``, rad^2 and m^2, where the
        true normal is ``normalize(normal + delta1 * tangents[0] + delta2 * tangents[1])``
        (small-angle error coordinates; see :func:`plane_tangent_basis`).
    kind : str — ``"wall"``, ``"floor"`` or ``"ceiling"``.
    n_points : int — inliers of the fit.
    tangents : (2, 3) float — the basis of ``cov``'s angle coordinates; by default
        ``plane_tangent_basis(normal)``.
    """

    normal: np.ndarray
    d: float
    cov: np.ndarray
    kind: str
    n_points: int
    tangents: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        if self.kind not in PLANE_KINDS:
            raise ValueError(f"plane kind must be one of {PLANE_KINDS}, got {self.kind!r}")
        n = np.asarray(self.normal, dtype=float)
        n = n / np.linalg.norm(n)
        object.__setattr__(self, "normal", _frozen_array(n, (3,)))
        object.__setattr__(self, "d", float(self.d))
        object.__setattr__(self, "cov", _frozen_array(self.cov, (3, 3)))
        object.__setattr__(self, "n_points", int(self.n_points))
        t = plane_tangent_basis(n) if self.tangents is None else self.tangents
        object.__setattr__(self, "tangents", _frozen_array(t, (2, 3)))
