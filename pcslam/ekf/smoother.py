"""Batch smoothing of a SLAM run: every pose revised by every observation (GraphSLAM).

The EKF is a filter: a pose is estimated from what was seen *up to* it and never revised,
so the first stretch of a route keeps the errors of a young map, and a wall re-observed
at the end of a loop corrects only the current pose. This pass solves the same problem
over the whole run at once, with the filter's own inputs and decisions:

- one variable per filter step (the robot pose) and per landmark (a line's ``(rho,
  alpha)``, a point's ``(x, y)``), started from the online estimate;
- a motion factor per step: the motion input the filter predicted with (wheels, or wheels
  fused with scan matching) and its covariance;
- an observation factor per association the filter applied: the observation, its noise
  and the landmark's measurement model (:mod:`pcslam.ekf.models`), so the factors are
  exactly the filter's;
- Gauss-Newton on the sparse normal equations (the first pose held at the known start),
  with a Cauchy weight on the observation factors: an association the rest of the run
  contradicts loses its pull instead of bending the path.

Frames that were not filter steps (``experimental.slam.schedule.step_period``,
``step_every``) follow the correction of the steps around them. Ground truth is never
used. numpy/scipy only."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import sparse

from pcslam.ekf.layout import EKFError, landmark_mean
from pcslam.geometry.se2 import compose, inverse, relative, wrap_angle


@dataclass
class SmoothedRun:
    """What the smoother produced.

    Attributes
    ----------
    poses : (k, 3) float — every frame's smoothed pose.
    landmarks : dict id -> (2,) float — smoothed landmark parameters.
    iterations : int — Gauss-Newton iterations run.
    cost : (2,) float — total weighted squared error before and after.
    downweighted : int — observation factors left with less than half their weight.
    downweighted_loops : int — loop closures left with less than half their weight.
    """

    poses: np.ndarray
    landmarks: dict[int, np.ndarray]
    iterations: int
    cost: tuple[float, float]
    downweighted: int
    downweighted_loops: int = 0

    def summary(self) -> dict[str, Any]:
        return {
            "iterations": self.iterations,
            "cost_before": round(self.cost[0], 3),
            "cost_after": round(self.cost[1], 3),
            "downweighted_observations": self.downweighted,
            "downweighted_loops": self.downweighted_loops,
        }


def _motion_errors(x: np.ndarray, ii, jj, z):
    """Errors ``z^-1 (x_i^-1 x_j)`` of relative-pose factors and their Jacobians."""
    xi = x[ii]
    d = relative(xi, x[jj])  # x_j seen from x_i
    e = relative(z, d)
    ci, si = np.cos(xi[:, 2]), np.sin(xi[:, 2])
    cz, sz = np.cos(z[:, 2]), np.sin(z[:, 2])
    m = len(ii)
    # A = R_z^T R_i^T: de_xy/dt_j = A, de_xy/dt_i = -A, de_xy/dth_i = R_z^T (d_y, -d_x).
    ja = np.zeros((m, 3, 3))
    jb = np.zeros((m, 3, 3))
    jb[:, 0, 0], jb[:, 0, 1] = cz * ci - sz * si, cz * si + sz * ci
    jb[:, 1, 0], jb[:, 1, 1] = -sz * ci - cz * si, -sz * si + cz * ci
    ja[:, :2, :2] = -jb[:, :2, :2]
    ja[:, 0, 2] = cz * d[:, 1] - sz * d[:, 0]
    ja[:, 1, 2] = -sz * d[:, 1] - cz * d[:, 0]
    ja[:, 2, 2] = -1.0
    jb[:, 2, 2] = 1.0
    return e, ja, jb


def _regularised_inverses(cov: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """Information matrices of a stack of covariances, symmetrised and floored (a batch;
    :func:`pcslam.ekf.filter.spd_inverse` inverts one innovation and may refuse)."""
    c = 0.5 * (cov + np.swapaxes(cov, -1, -2)) + floor
    return np.linalg.inv(c)


@dataclass
class _FactorGraph:
    """A run's factors as arrays over the variables: the poses of ``frames`` (slot order),
    then the landmarks ``landmark_ids`` (2 parameters each)."""

    frames: np.ndarray  # (n_p,) frame of each pose variable
    landmark_ids: list[int]
    is_line: np.ndarray  # (n_l,) bool: the landmark's angle wraps
    # Relative-pose factors (motion inputs, then loop closures): slots, measurement, info.
    ma: np.ndarray
    mb: np.ndarray
    mz: np.ndarray
    minfo: np.ndarray
    is_loop: np.ndarray
    loop_cauchy: float
    # Observation factors: pose slot, landmark slot, observation, info; grouped by model.
    of: np.ndarray
    ol: np.ndarray
    oz: np.ndarray
    oinfo: np.ndarray
    groups: list[tuple[np.ndarray, Any]]
    cauchy: float

    @property
    def n_p(self) -> int:
        return len(self.frames)

    @property
    def n_var(self) -> int:
        return 3 * self.n_p + 2 * len(self.landmark_ids)


def _factor_graph(poses, motions, observations, landmarks, loops, cauchy, loop_cauchy):
    """The factor graph of :func:`smooth`'s inputs and its starting point ``(x, lm)``."""
    # Variables: the frames that some factor touches, then the observed landmarks.
    used = {0}
    for a, b, _, _ in (*motions, *loops):
        used.update((a, b))
    for f, *_ in observations:
        used.add(f)
    var_frames = np.array(sorted(used), dtype=int)
    slot = {int(f): i for i, f in enumerate(var_frames)}
    lm_ids = sorted({lm for _, lm, *_ in observations})
    lslot = {lm: i for i, lm in enumerate(lm_ids)}
    x = poses[var_frames].copy()
    lm = np.array([np.asarray(landmarks[i], float) for i in lm_ids]).reshape(-1, 2)
    is_line = np.zeros(len(lm_ids), dtype=bool)
    for _, i, _, _, model in observations:
        is_line[lslot[i]] = model.kind == "line"

    # Relative-pose factors: the motion inputs, then the loop closures (robust).
    rel = [*motions, *loops]
    minfo = _regularised_inverses(
        np.array([q for *_, q in rel], dtype=float).reshape(-1, 3, 3),
        np.diag([1e-8, 1e-8, 1e-10]),
    )
    oinfo = _regularised_inverses(
        np.array([r for _, _, _, r, _ in observations], dtype=float).reshape(-1, 2, 2),
        1e-12 * np.eye(2),
    )
    by_model: dict[int, list[int]] = {}
    models: dict[int, Any] = {}
    for n, (*_, model) in enumerate(observations):
        by_model.setdefault(id(model), []).append(n)
        models[id(model)] = model
    graph = _FactorGraph(
        frames=var_frames,
        landmark_ids=lm_ids,
        is_line=is_line,
        ma=np.array([slot[a] for a, _, _, _ in rel], dtype=int),
        mb=np.array([slot[b] for _, b, _, _ in rel], dtype=int),
        mz=np.array([u for _, _, u, _ in rel], dtype=float).reshape(-1, 3),
        minfo=minfo,
        is_loop=np.arange(len(rel)) >= len(motions),
        loop_cauchy=cauchy if loop_cauchy is None else loop_cauchy,
        of=np.array([slot[f] for f, *_ in observations], dtype=int),
        ol=np.array([lslot[i] for _, i, *_ in observations], dtype=int),
        oz=np.array([z for _, _, z, _, _ in observations], dtype=float).reshape(-1, 2),
        oinfo=oinfo,
        groups=[(np.array(ix, dtype=int), models[key]) for key, ix in by_model.items()],
        cauchy=cauchy,
    )
    return graph, x, lm


def _relative_terms(g: _FactorGraph, x, rows, cols, vals, grad) -> tuple[float, np.ndarray]:
    """Add the relative-pose factors (motion inputs; loop closures Cauchy-weighted) to the
    normal equations; their cost and weights."""
    e, ja, jb = _motion_errors(x, g.ma, g.mb, g.mz)
    chi2 = np.einsum("mi,mij,mj->m", e, g.minfo, e)
    cost = 0.0 + float(chi2.sum())
    rel_w = np.where(g.is_loop, 1.0 / (1.0 + chi2 / g.loop_cauchy**2), 1.0)
    winfo = g.minfo * rel_w[:, None, None]
    idx = np.stack([3 * g.ma[:, None] + np.arange(3), 3 * g.mb[:, None] + np.arange(3)], 1)
    blocks = np.stack([ja, jb], axis=1)
    h = np.einsum("maki,mkl,mblj->mabij", blocks, winfo, blocks)
    gr = np.einsum("maki,mkl,ml->mai", blocks, winfo, e)
    rows.append(np.broadcast_to(idx[:, :, None, :, None], h.shape).ravel())
    cols.append(np.broadcast_to(idx[:, None, :, None, :], h.shape).ravel())
    vals.append(h.ravel())
    np.add.at(grad, idx.ravel(), gr.ravel())
    return cost, rel_w


def _observation_terms(g: _FactorGraph, x, lm, rows, cols, vals, grad, cost):
    """Add the observation factors (2-D: lines and points), Cauchy-weighted, a model at a
    time, to the normal equations; ``cost`` plus theirs, and their weights."""
    weights = np.ones(len(g.of))
    for ix, model in g.groups:
        p, li = g.of[ix], g.ol[ix]
        z_hat, h_r, h_l = model.linearize_pairs(x[p], lm[li])
        r = model.residual_pairs(g.oz[ix], z_hat)  # z - h(x)
        info = g.oinfo[ix]
        chi2 = np.einsum("ni,nij,nj->n", r, info, r)
        w = 1.0 / (1.0 + chi2 / g.cauchy**2)
        weights[ix] = w
        cost += float(chi2.sum())
        wi = info * w[:, None, None]
        jr, jl = -h_r, -h_l  # d(z - h)/dx
        pi = 3 * p[:, None] + np.arange(3)
        lj = 3 * g.n_p + 2 * li[:, None] + np.arange(2)
        for ia, ja_ in ((pi, jr), (lj, jl)):
            for ib, jb_ in ((pi, jr), (lj, jl)):
                blk = np.einsum("nki,nkl,nlj->nij", ja_, wi, jb_)
                rows.append(np.broadcast_to(ia[:, :, None], blk.shape).ravel())
                cols.append(np.broadcast_to(ib[:, None, :], blk.shape).ravel())
                vals.append(blk.ravel())
        np.add.at(grad, pi.ravel(), np.einsum("nki,nkl,nl->ni", jr, wi, r).ravel())
        np.add.at(grad, lj.ravel(), np.einsum("nki,nkl,nl->ni", jl, wi, r).ravel())
    return cost, weights


def _linearise(g: _FactorGraph, x, lm):
    """Normal equations (sparse Hessian, gradient) of every factor at ``(x, lm)``, the
    total cost, and the observation and loop-closure weights."""
    rows, cols, vals = [], [], []
    grad = np.zeros(g.n_var)
    cost, rel_w = _relative_terms(g, x, rows, cols, vals, grad)
    cost, weights = _observation_terms(g, x, lm, rows, cols, vals, grad, cost)
    hess = sparse.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(g.n_var, g.n_var),
    ).tocsc()
    return hess, grad, cost, (weights, rel_w[g.is_loop])


def smooth(
    poses: np.ndarray,
    motions: Sequence[tuple[int, int, np.ndarray, np.ndarray]],
    observations: Sequence[tuple[int, int, np.ndarray, np.ndarray, Any]],
    landmarks: dict[int, np.ndarray],
    *,
    loops: Sequence[tuple[int, int, np.ndarray, np.ndarray]] = (),
    iterations: int = 20,
    cauchy: float = 3.0,
    loop_cauchy: float | None = None,
    tolerance: float = 1e-6,
) -> SmoothedRun:
    """Solve the run's factor graph.

    Parameters
    ----------
    poses : (k, 3) float — the online estimate of every frame (the starting point; frame
        0 is held fixed).
    motions : ``(a, b, u, q)`` — the motion input ``u`` (3,) from frame ``a`` to frame
        ``b`` and its covariance ``q`` (3, 3).
    observations : ``(frame, landmark id, z, R, model)`` — an applied association: the
        observation, its noise and the :class:`~pcslam.ekf.models.MeasurementModel`.
    landmarks : id -> (2,) float — the online landmark estimates.
    loops : ``(a, b, z, cov)`` — loop closures: frame ``b`` seen from frame ``a`` (as
        :mod:`pcslam.mapping.loops` measures them), Cauchy-weighted like observations.
    iterations, tolerance : Gauss-Newton limits (largest step component).
    cauchy : scale, in standard deviations, of the observation factors' Cauchy weight.
    loop_cauchy : the same for the loop closures (default: ``cauchy``).

    Returns
    -------
    SmoothedRun
    """
    poses = np.asarray(poses, dtype=float)
    g, x, lm = _factor_graph(poses, motions, observations, landmarks, loops, cauchy, loop_cauchy)
    n_p = g.n_p
    cost0 = None
    n_it = 0
    for n_it in range(1, iterations + 1):  # noqa: B007 (the count is reported)
        hess, grad, cost, _ = _linearise(g, x, lm)
        if cost0 is None:
            cost0 = cost
        step = np.zeros(g.n_var)
        step[3:] = _solve(hess[3:, 3:], -grad[3:], 3 * n_p - 3)  # frame 0: the known start
        x = x + step[: 3 * n_p].reshape(n_p, 3)
        x[:, 2] = wrap_angle(x[:, 2])
        lm = lm + step[3 * n_p :].reshape(-1, 2)
        lm[g.is_line, 1] = wrap_angle(lm[g.is_line, 1])
        if np.max(np.abs(step)) < tolerance:
            break
    _, _, cost1, (weights, loop_w) = _linearise(g, x, lm)
    out = _spread(poses, g.frames, poses[g.frames], x)
    return SmoothedRun(
        poses=out,
        landmarks={lid: lm[i].copy() for i, lid in enumerate(g.landmark_ids)},
        iterations=n_it,
        cost=(float(cost0 or 0.0), float(cost1)),
        downweighted=int((weights < 0.5).sum()),
        downweighted_loops=int((loop_w < 0.5).sum()),
    )


def _solve(hess, rhs: np.ndarray, n_pose: int) -> np.ndarray:
    """Solve the normal equations ``hess @ step = rhs`` of a run: poses first, landmarks
    after.

    The landmarks are eliminated through the Schur complement of the pose block ``A``
    (``A^-1 B`` for the landmark columns ``B``), so the cost stays linear in the poses
    whatever sees what: a sparse LU of the whole matrix fills in when a few landmarks are
    seen from many poses. A chain of motion factors makes ``A`` banded (banded Cholesky);
    loop closures add entries off the band (sparse LU).
    """
    from scipy.linalg import cho_factor, cho_solve, solveh_banded
    from scipy.sparse.linalg import splu

    hess = hess.tocsr()
    a = hess[:n_pose, :n_pose].tocoo()
    band = int(np.max(np.abs(a.row - a.col))) if a.nnz else 0
    b = hess[:n_pose, n_pose:].toarray()
    c = hess[n_pose:, n_pose:].toarray()
    rp, rl = rhs[:n_pose], rhs[n_pose:]
    rhs_a = np.column_stack([b, rp])
    if band <= 8:
        ab = np.zeros((band + 1, n_pose))
        low = a.row >= a.col
        np.add.at(ab, (a.row[low] - a.col[low], a.col[low]), a.data[low])
        y = solveh_banded(ab, rhs_a, lower=True)
    else:
        y = splu(a.tocsc()).solve(rhs_a)
    if b.shape[1] == 0:
        return y[:, -1]
    ainv_b, ainv_rp = y[:, :-1], y[:, -1]
    schur = c - b.T @ ainv_b
    dl = cho_solve(cho_factor(0.5 * (schur + schur.T)), rl - b.T @ ainv_rp)
    dp = ainv_rp - ainv_b @ dl
    return np.concatenate([dp, dl])


def _spread(poses: np.ndarray, at: np.ndarray, before: np.ndarray, after: np.ndarray):
    """Every frame moved by the correction of the solved frames ``at`` around it."""
    if len(at) == len(poses):
        out = np.asarray(after, float).copy()
        out[:, 2] = wrap_angle(out[:, 2])
        return out
    corr = compose(after, inverse(before))  # after = corr (+) before, in the world frame
    idx = np.arange(len(poses))
    if len(at) == 1:
        c = np.broadcast_to(corr[0], (len(poses), 3))
    else:
        seg = np.clip(np.searchsorted(at, idx, side="right") - 1, 0, len(at) - 2)
        a, b = at[seg], at[seg + 1]
        t = np.clip(np.where(b > a, (idx - a) / np.maximum(b - a, 1), 0.0), 0.0, 1.0)[:, None]
        dc = corr[seg + 1] - corr[seg]
        dc[:, 2] = wrap_angle(dc[:, 2])
        c = corr[seg] + t * dc
    out = compose(c, poses)
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def smooth_run(
    result,
    *,
    loops: Sequence = (),
    cauchy: float = 3.0,
    loop_cauchy: float | None = None,
    iterations: int = 20,
) -> SmoothedRun:
    """Smooth a :class:`~pcslam.slam.SlamResult` with its own inputs and associations.

    Needs ``result.inputs`` (kept in memory by a run) and ``result.matches``; ``loops``
    are extra relative-pose factors (see :func:`smooth`).

    Raises
    ------
    EKFError — the result carries no inputs (a result read back from files).
    """
    if not result.inputs or len(result.inputs) != len(result.poses):
        raise EKFError(
            "smoothing needs the run's per-frame inputs, which only a run in memory has: "
            "run SLAM and smooth in the same process."
        )
    motions = []
    last = 0
    for k, fi in enumerate(result.inputs):
        if k == 0 or fi.u is None:
            continue
        motions.append((last, k, np.asarray(fi.u, float), np.asarray(fi.q, float)))
        last = k
    observations = []
    for f, obs_i, lm_id in np.asarray(result.matches, dtype=int).reshape(-1, 3):
        z, r, model = result.inputs[f].obs[obs_i]
        observations.append((int(f), int(lm_id), np.asarray(z, float), np.asarray(r), model))
    lms = {int(lm["id"]): landmark_mean(lm) for lm in result.landmarks}
    observations = [o for o in observations if o[1] in lms]
    return smooth(
        result.poses,
        motions,
        observations,
        lms,
        loops=loops,
        cauchy=cauchy,
        loop_cauchy=loop_cauchy,
        iterations=iterations,
    )


__all__ = ["SmoothedRun", "smooth", "smooth_run"]
