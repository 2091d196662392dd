"""Trajectory files: TUM (``t tx ty tz qx qy qz qw``) with full-precision time stamps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pcslam import PcslamError
from pcslam.geometry.se3 import quaternion_from_yaw, yaw_from_quaternion
from pcslam.io.atomic import atomic_path


def write_tum(path: str | Path, stamps: np.ndarray, poses: np.ndarray, z=0.0) -> Path:
    """Write planar poses as a TUM trajectory, atomically.

    Parameters
    ----------
    stamps : (k,) float, s
    poses : (k, 3) float — ``(x, y, theta)``.
    z : float or (k,) float, m — height of each pose.
    """
    stamps = np.asarray(stamps, dtype=float)
    poses = np.asarray(poses, dtype=float)
    if poses.shape != (stamps.size, 3):
        raise PcslamError(f"{path}: need one (x, y, theta) pose per time stamp.")
    q = quaternion_from_yaw(poses[:, 2])
    zz = np.broadcast_to(np.asarray(z, dtype=float), stamps.shape)
    table = np.column_stack([stamps, poses[:, 0], poses[:, 1], zz, q])
    path = Path(path)
    with atomic_path(path) as tmp:
        # repr-exact floats: 17 significant digits keep every stamp and pose bit-exact.
        np.savetxt(tmp, table, fmt="%.17g", header="timestamp tx ty tz qx qy qz qw")
    return path


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory as stamps ``(k,)`` and planar poses ``(k, 3)``.

    Raises :class:`PcslamError` for a file that is not text, and naming the line that is
    not 8 finite numbers or whose quaternion is zero (no orientation).
    """
    path = Path(path)
    if not path.is_file():
        raise PcslamError(f"{path}: trajectory file not found.")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise PcslamError(
            f"{path}: not a text file (byte {exc.start} is not UTF-8); a TUM trajectory is "
            "lines of 't tx ty tz qx qy qz qw'."
        ) from None
    rows = []
    for i, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            vals = []
        if len(vals) != 8:
            raise PcslamError(
                f"{path}:{i}: expected 8 numbers 't tx ty tz qx qy qz qw', got {line[:60]!r}."
            )
        if not all(math.isfinite(v) for v in vals):
            raise PcslamError(
                f"{path}:{i}: a value is not finite (nan or inf) in {line[:60]!r}; a pose "
                "needs 8 finite numbers (a run that diverged cannot be scored)."
            )
        if not any(vals[4:8]):
            raise PcslamError(f"{path}:{i}: the quaternion is 0 0 0 0 (no orientation).")
        rows.append(vals)
    if not rows:
        raise PcslamError(f"{path}: no poses in the file.")
    a = np.array(rows)
    return a[:, 0], np.column_stack([a[:, 1], a[:, 2], yaw_from_quaternion(a[:, 4:8])])


def write_kitti(path: str | Path, poses: np.ndarray, z=0.0) -> Path:
    """Write planar poses as KITTI rows (the 3x4 ``[R | t]`` of each pose), atomically."""
    from pcslam.geometry.se3 import se3_from_pose2

    poses = np.asarray(poses, dtype=float)
    zz = np.broadcast_to(np.asarray(z, dtype=float), poses.shape[:1])
    m = se3_from_pose2(poses)
    m[:, 2, 3] = zz
    path = Path(path)
    with atomic_path(path) as tmp:
        np.savetxt(tmp, m[:, :3, :].reshape(-1, 12), fmt="%.17g")
    return path
