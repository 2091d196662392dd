"""Trajectory error: absolute (ATE, unaligned or Umeyama-aligned) and relative (RPE) pose
error of planar trajectories, and matching two trajectories by time.

The figures follow evo's definitions (``evo_ape``, ``evo_rpe``) in SE(2); the tests check
them against evo on the same TUM files. numpy only.
"""

from __future__ import annotations

import numpy as np

from pcslam.geometry.se2 import relative, wrap_angle


def umeyama_2d(
    src: np.ndarray, dst: np.ndarray, *, with_scale: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform (no scale) taking ``src`` points onto ``dst``; with
    ``with_scale``, the similarity transform (Umeyama's scale, as ``evo_ape -as``).

    Parameters
    ----------
    src, dst : (k, 2) float, m — corresponding points.

    Returns
    -------
    R : (2, 2) rotation (times the scale ``s`` with ``with_scale``; ``s = sqrt(det R)``),
    t : (2,) translation with ``dst ≈ src @ R.T + t``.
    """
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    u, sing, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, d]) @ vt
    if with_scale:
        var = float(np.mean(np.sum((src - mu_s) ** 2, axis=1)))
        rot = rot * (float(sing[0] + d * sing[1]) / var if var > 0 else 1.0)
    return rot, mu_d - rot @ mu_s


def align_poses(
    estimate: np.ndarray, reference: np.ndarray, *, with_scale: bool = False
) -> tuple[np.ndarray, float]:
    """``estimate`` (k, 3) moved onto ``reference`` (k, 3) by the least-squares SE(2) fit
    of their positions (:func:`umeyama_2d`; Sim(2) with ``with_scale``), headings turned
    with it; and the scale (1 without ``with_scale``)."""
    m, t = umeyama_2d(estimate[:, :2], reference[:, :2], with_scale=with_scale)
    out = np.array(estimate, dtype=float, copy=True)
    out[:, :2] = estimate[:, :2] @ m.T + t
    out[:, 2] = estimate[:, 2] + np.arctan2(m[1, 0], m[0, 0])
    return out, float(np.sqrt(np.linalg.det(m)))


def ate(reference: np.ndarray, estimate: np.ndarray, *, align: bool = False) -> dict[str, float]:
    """Absolute trajectory error of planar poses matched one to one.

    Parameters
    ----------
    reference, estimate : (k, 3) float — poses ``(x, y, theta)`` at the same times.
    align : bool — first align the estimate to the reference with an SE(2) Umeyama fit
        (as ``evo_ape -a``); unaligned is the right figure when the start pose is known.

    Returns
    -------
    dict with ``rmse``, ``mean``, ``median``, ``max`` (m) of the position error and
    ``rot_rmse_deg`` of the heading error.
    """
    reference = np.asarray(reference, dtype=float)
    estimate = np.asarray(estimate, dtype=float)
    if reference.shape != estimate.shape or reference.ndim != 2 or reference.shape[1] < 3:
        raise ValueError("reference and estimate must both be (k, 3) with the same k")
    if align:
        estimate = align_poses(estimate, reference)[0]
    xy = estimate[:, :2]
    th = estimate[:, 2]
    e = np.hypot(*(xy - reference[:, :2]).T)
    dth = wrap_angle(th - reference[:, 2])
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "max": float(e.max()),
        "rot_rmse_deg": float(np.degrees(np.sqrt(np.mean(dth**2)))),
    }


def associate(
    stamps_a: np.ndarray, stamps_b: np.ndarray, max_dt: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """Match two trajectories by time: each stamp to the nearest stamp of the other.

    As evo's ``associate_trajectories`` (nearest time): the search starts from the
    trajectory with fewer stamps, so none of its stamps is lost; each of those takes the
    nearest stamp of the other one (the earlier one on a tie) if it lies within
    ``max_dt``. A stamp of the longer trajectory may be matched more than once only when
    the shorter one has stamps closer together than the longer one.

    Parameters
    ----------
    stamps_a, stamps_b : (ka,) and (kb,) float, s — need not be sorted.
    max_dt : float, s — the largest accepted time difference (evo's ``--t_max_diff``).

    Returns
    -------
    idx_a, idx_b : (m,) int — indices of matched stamps, ``stamps_a[idx_a]`` paired with
    ``stamps_b[idx_b]``, in increasing time of the shorter trajectory.
    """
    a = np.asarray(stamps_a, dtype=float).ravel()
    b = np.asarray(stamps_b, dtype=float).ravel()
    if max_dt < 0:
        raise ValueError(f"max_dt must be >= 0, got {max_dt}")
    if len(b) < len(a):
        ib, ia = associate(b, a, max_dt)
        return ia, ib
    empty = np.zeros(0, dtype=int)
    if not len(a) or not len(b):
        return empty, empty
    order_a = np.argsort(a, kind="stable")
    order_b = np.argsort(b, kind="stable")
    sa, sb = a[order_a], b[order_b]
    hi = np.clip(np.searchsorted(sb, sa, side="right"), 0, len(sb) - 1)
    lo = np.maximum(hi - 1, 0)
    d_hi = np.abs(sb[hi] - sa)
    d_lo = np.where(hi > 0, np.abs(sa - sb[lo]), np.inf)
    pick = np.where(d_lo <= d_hi, lo, hi)
    ok = np.minimum(d_lo, d_hi) <= max_dt
    return order_a[ok], order_b[pick[ok]]


def path_length(poses: np.ndarray) -> np.ndarray:
    """Travelled distance along a planar path, from its first pose.

    Parameters
    ----------
    poses : (k, 2+) float — positions ``(x, y, ...)``, m.

    Returns
    -------
    (k,) float, m — cumulative distance, 0 at the first pose.
    """
    xy = np.asarray(poses, dtype=float)[:, :2]
    steps = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _pairs(
    reference: np.ndarray, stamps: np.ndarray | None, delta: float, unit: str
) -> list[tuple[int, int]]:
    """Consecutive index pairs ``delta`` apart (evo's ``all_pairs=False``)."""
    k = len(reference)
    if unit == "frames":
        step = int(delta)
        if step != delta or step < 1:
            raise ValueError(f"delta in frames must be a positive integer, got {delta}")
        ids = list(range(0, k, step))
    else:
        if unit == "m":
            xy = reference[:, :2]
            inc = np.hypot(*np.diff(xy, axis=0).T) if k > 1 else np.zeros(0)
        elif unit == "s":
            if stamps is None:
                raise ValueError("rpe with unit='s' needs the stamps")
            inc = np.diff(np.asarray(stamps, dtype=float))
        else:
            raise ValueError(f"unit must be 'm', 's' or 'frames', got {unit!r}")
        # Greedy, as evo: the next pose is the first whose distance from the last chosen
        # one reaches delta; the distance then restarts from zero (the excess is dropped).
        ids = [0]
        run = 0.0
        for i, d in enumerate(inc, start=1):
            run += float(d)
            if run >= delta:
                ids.append(i)
                run = 0.0
    return list(zip(ids, ids[1:], strict=False))


def rpe(
    reference: np.ndarray,
    estimate: np.ndarray,
    stamps: np.ndarray | None = None,
    *,
    delta: float,
    unit: str = "m",
    pairs_from: str = "reference",
) -> dict[str, float]:
    """Relative pose error of planar poses over consecutive pairs ``delta`` apart.

    The pairs are chosen as evo's ``evo_rpe --delta D --delta_unit m`` without
    ``--all_pairs``: starting at the first pose, the next pose of the chain is the first
    at which the distance travelled since the previous one reaches ``delta``; each
    consecutive pair ``i -> j`` of the chain is scored. For each, the relative motions
    ``Q = ⊖ref_i ⊕ ref_j`` and ``P = ⊖est_i ⊕ est_j`` give the error ``E = ⊖Q ⊕ P``;
    its translation norm and its heading are the errors (the TUM RGB-D definition, in
    SE(2): path lengths are planar, heights ignored).

    Parameters
    ----------
    reference, estimate : (k, 3) float — poses ``(x, y, theta)`` at the same times, m, rad.
    stamps : (k,) float, s, or None — needed only for ``unit="s"``.
    delta : float — spacing of the pairs, in ``unit``.
    unit : ``"m"`` (travelled distance), ``"s"`` (time) or ``"frames"`` (pose count).
    pairs_from : ``"reference"`` (default) or ``"estimate"`` — whose path spaces the pairs
        (evo chooses them along the estimate unless ``--pairs_from_reference``).

    Returns
    -------
    dict with
        ``pairs``: number of pairs (0 when the path is shorter than ``delta``; then every
        figure is NaN);
        ``rmse``, ``mean``, ``median``, ``max``: translation error, m;
        ``rot_rmse_deg``, ``rot_mean_deg``, ``rot_max_deg``: heading error, deg;
        ``length_m``: mean reference path length of a pair, m;
        ``drift_pct``: mean translation error per path length, % (m per 100 m);
        ``rot_drift_deg_per_m``: mean heading error per path length, deg/m.
    """
    reference = np.asarray(reference, dtype=float)
    estimate = np.asarray(estimate, dtype=float)
    if reference.shape != estimate.shape or reference.ndim != 2 or reference.shape[1] < 3:
        raise ValueError("reference and estimate must both be (k, 3) with the same k")
    if not delta > 0:
        raise ValueError(f"delta must be > 0, got {delta}")
    if pairs_from not in ("reference", "estimate"):
        raise ValueError(f"pairs_from must be 'reference' or 'estimate', got {pairs_from!r}")
    spacer = reference if pairs_from == "reference" else estimate
    pairs = np.array(_pairs(spacer, stamps, delta, unit), dtype=int).reshape(-1, 2)
    nan = float("nan")
    if not len(pairs):
        keys = ("rmse", "mean", "median", "max", "rot_rmse_deg", "rot_mean_deg", "rot_max_deg")
        out = {"pairs": 0, **dict.fromkeys(keys, nan)}
        out.update(length_m=nan, drift_pct=nan, rot_drift_deg_per_m=nan)
        return out
    i, j = pairs[:, 0], pairs[:, 1]
    q = relative(reference[i, :3], reference[j, :3])
    p = relative(estimate[i, :3], estimate[j, :3])
    e = relative(q, p)
    trans = np.hypot(e[:, 0], e[:, 1])
    rot = np.degrees(np.abs(wrap_angle(e[:, 2])))
    dist = path_length(reference)
    seg = dist[j] - dist[i]
    ok = seg > 0
    drift = float(np.mean(trans[ok] / seg[ok]) * 100) if ok.any() else nan
    rdrift = float(np.mean(rot[ok] / seg[ok])) if ok.any() else nan
    return {
        "pairs": len(pairs),
        "rmse": float(np.sqrt(np.mean(trans**2))),
        "mean": float(trans.mean()),
        "median": float(np.median(trans)),
        "max": float(trans.max()),
        "rot_rmse_deg": float(np.sqrt(np.mean(rot**2))),
        "rot_mean_deg": float(rot.mean()),
        "rot_max_deg": float(rot.max()),
        "length_m": float(seg.mean()),
        "drift_pct": drift,
        "rot_drift_deg_per_m": rdrift,
    }
