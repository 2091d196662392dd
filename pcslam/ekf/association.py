"""Data association: χ² gates, nearest neighbour, JCBB and the tentative landmark list.

An observation is a tuple ``(z, R, model)``: the measurement ``z (m,)``, its covariance
``R (m, m)`` and the :class:`~pcslam.ekf.models.MeasurementModel` that predicts it (which
also fixes the landmark kind it can match). Gates are given as χ² *quantiles* (the
``gate`` / ``gate_new`` fields of :class:`pcslam.config.AssociationConfig`) and turned
into thresholds for each observation's degrees of freedom, so lines, points and later
3-DoF planes share one setting.

Each observation ends in one of three decisions:

- ``"match"``: within the association gate of a landmark (each landmark at most once);
- ``"new"``: beyond the *new* gate of every candidate: a landmark not yet in the map,
  to be handed to the :class:`TentativeList`;
- ``"ambiguous"``: in between (or lost a conflict): ignored this frame, because using it
  either way risks a wrong match or a duplicate landmark.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import gammaincinv

from pcslam.ekf.layout import EKFError
from pcslam.ekf.models import MeasurementModel

if TYPE_CHECKING:
    from collections.abc import Sequence

    from pcslam.ekf.filter import EkfFilter, Innovation

__all__ = [
    "Decision",
    "Promotion",
    "Tentative",
    "TentativeList",
    "chi2_gate",
    "jcbb",
    "joint_mahalanobis",
    "nearest_neighbour",
]

Observation = tuple  # (z (m,), R (m, m), MeasurementModel)


@lru_cache(maxsize=256)
def chi2_gate(quantile: float, dof: int) -> float:
    """Threshold on a squared Mahalanobis distance: the χ² ``quantile`` for ``dof``.

    Parameters
    ----------
    quantile : float in (0, 1), e.g. 0.99
    dof : int, the dimension of the innovation

    Returns
    -------
    float, e.g. ``chi2_gate(0.99, 2) == 9.21...``
    """
    if not 0.0 < quantile < 1.0:
        raise EKFError(f"a gate is a chi2 quantile in (0, 1), got {quantile}")
    # chi2.ppf(q, k) is 2 * gammaincinv(k / 2, q), without importing scipy.stats (slow).
    return float(2.0 * gammaincinv(0.5 * int(dof), quantile))


@dataclass(frozen=True)
class Decision:
    """What to do with one observation of a scan.

    Attributes
    ----------
    obs : int — index of the observation in the list given.
    kind : str — ``"match"``, ``"new"`` or ``"ambiguous"``.
    lm_id : int or None — the matched landmark (``"match"`` only).
    d2 : float — squared Mahalanobis distance to the matched landmark, or else the
        smallest over the candidates (inf when there was no candidate of its kind).
    """

    obs: int
    kind: str
    lm_id: int | None
    d2: float

    @property
    def matched(self) -> bool:
        return self.kind == "match"


#: Coarse pre-gate (measurement units: m and rad). A pair this far apart in the
#: measurement space cannot pass a chi-square gate unless the filter has already lost
#: the robot by metres, so its full innovation (the costly part: a few hundred per
#: frame) is not computed and its distance counts as infinite.
PREGATE = (1.0, 0.35)

#: Candidates past the pre-gate from which their gating distances are computed in one
#: vectorised call (:meth:`EkfFilter.gate_distances`) instead of pair by pair: below it the
#: fixed cost of the batch is more than the pairs' (a wall in a building has a few
#: candidates, a rough rock wall can have hundreds).
BATCH_GATE_MIN = 8


def _predict_all(r: np.ndarray, model: MeasurementModel, means: np.ndarray) -> np.ndarray:
    """Predicted measurements ``(C, 2)`` of landmarks ``means (C, 2)`` of one kind from
    the robot pose ``r``, vectorised."""
    means = means.reshape(-1, 2)
    mx, my, mphi = model.mount
    c, s = math.cos(r[2]), math.sin(r[2])
    xs, ys, ths = r[0] + c * mx - s * my, r[1] + s * mx + c * my, r[2] + mphi
    if model.kind == "line":
        rho = model.signed_rho(r, means)
        alpha = means[:, 1] - ths
        flip = rho < 0
        rho = np.abs(rho)
        alpha = np.where(flip, alpha + math.pi, alpha)
        return np.column_stack([rho, alpha])
    dx, dy = means[:, 0] - xs, means[:, 1] - ys
    return np.column_stack([np.hypot(dx, dy), np.arctan2(dy, dx) - ths])


def _means(x: np.ndarray, starts: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """The blocks' means stacked ``(C, m)``, for blocks of one dim (an empty array for
    none, as ``np.array([])`` gives)."""
    if starts.size == 0:
        return np.array([], dtype=float)
    m = int(dims[0])
    if not (dims == m).all():
        return np.array([x[a : a + d] for a, d in zip(starts, dims, strict=True)], dtype=float)
    return x[starts[:, None] + np.arange(m)]


def _individual(
    filt: EkfFilter,
    observations: Sequence[Observation],
    candidate_ids: Sequence[int],
    innovations_needed: bool = True,
) -> tuple[np.ndarray, dict[tuple[int, int], Innovation]]:
    """Squared distances ``(M, C)`` (inf across kinds) and the innovations of each pair
    (only with ``innovations_needed``; without, the distances of a 2-D line or point
    observation with at least ``BATCH_GATE_MIN`` candidates come from
    :meth:`EkfFilter.gate_distances`, vectorised over the pairs)."""
    cands = list(candidate_ids)
    d2 = np.full((len(observations), len(cands)), np.inf)
    innovations: dict[tuple[int, int], Innovation] = {}
    layout = filt.layout
    kinds, starts, dims = layout.landmark_rows(cands)
    # Per model (kind and mount: the scan's lines and the wall planes' share a kind):
    # the candidates of its kind the sensor can see at all, and their predictions.
    predicted: dict[tuple, tuple[np.ndarray, np.ndarray | None]] = {}
    x = filt.x
    for i, (z, R, model) in enumerate(observations):
        key = (model.kind, model.mount)
        if key not in predicted:
            cols = np.flatnonzero(kinds == model.kind)
            means = _means(x, starts[cols], dims[cols])
            if cols.size:
                seen = model.facing(x[:3], means)
                cols, means = cols[seen], means[seen]
            fast = model.dim == 2 and model.kind in ("line", "point")
            predicted[key] = (cols, _predict_all(x[:3], model, means) if fast else None)
        cols, zhat = predicted[key]
        near = cols
        if zhat is not None:
            dz = np.abs(np.asarray(z, dtype=float) - zhat)
            dz[:, 1] = np.abs((dz[:, 1] + math.pi) % (2 * math.pi) - math.pi)
            near = cols[(dz[:, 0] < PREGATE[0]) & (dz[:, 1] < PREGATE[1])]
            if not innovations_needed and near.size >= BATCH_GATE_MIN:
                d2[i, near] = filt.gate_distances([cands[j] for j in near], z, R, model)
                continue
        for j in near:
            inn = filt.innovation(cands[j], z, R, model)
            innovations[i, int(j)] = inn
            d2[i, j] = inn.d2
    return d2, innovations


def _unmatched(i: int, row: np.ndarray, gate_new: float, dof: int) -> Decision:
    best = float(row.min()) if row.size else math.inf
    kind = "new" if best > chi2_gate(gate_new, dof) else "ambiguous"
    return Decision(i, kind, None, best)


def nearest_neighbour(
    filt: EkfFilter,
    observations: Sequence[Observation],
    candidate_ids: Sequence[int],
    gate_assoc: float = 0.99,
    gate_new: float = 0.9999,
) -> list[Decision]:
    """Individual-compatibility nearest-neighbour association with conflict resolution.

    Every pair (observation, landmark of the same kind) within the association gate is a
    candidate; pairs are accepted in order of increasing d² so that each observation and
    each landmark is used at most once (the closest claim wins a conflict).

    Parameters
    ----------
    filt : EkfFilter
    observations : sequence of ``(z, R, model)``
    candidate_ids : sequence of int — landmarks to consider (e.g. those in view).
    gate_assoc, gate_new : float — χ² quantiles (``gate_assoc < gate_new``).

    Returns
    -------
    list of Decision, one per observation, in order.
    """
    d2, _ = _individual(filt, observations, candidate_ids, innovations_needed=False)
    cands = list(candidate_ids)
    pairs = []
    for i, (_, _, model) in enumerate(observations):
        gate = chi2_gate(gate_assoc, model.dim)
        for j in np.flatnonzero(d2[i] <= gate):
            pairs.append((d2[i, j], i, int(j)))
    pairs.sort()
    out: dict[int, Decision] = {}
    used: set[int] = set()
    for dist, i, j in pairs:
        if i in out or j in used:
            continue
        out[i] = Decision(i, "match", cands[j], float(dist))
        used.add(j)
    return [
        out[i] if i in out else _unmatched(i, d2[i], gate_new, obs[2].dim)
        for i, obs in enumerate(observations)
    ]


def joint_mahalanobis(
    filt: EkfFilter, observations: Sequence[Observation], pairs: Sequence[tuple[int, int]]
) -> float:
    """Joint squared Mahalanobis distance of a hypothesis, with all cross-covariances.

    Parameters
    ----------
    filt : EkfFilter
    observations : sequence of ``(z, R, model)``
    pairs : sequence of ``(observation index, landmark id)``

    Returns
    -------
    float, ``nuᵀ S⁻¹ nu`` of the stacked innovations (inf if S is singular).
    """
    if not pairs:
        return 0.0
    ids = list(dict.fromkeys(lm for _, lm in pairs))
    idx = filt.layout.indices(ids, robot=True)
    col = {}
    c = 3
    for lm in ids:
        col[lm] = c
        c += filt.layout.dim_of(lm)
    rows = sum(observations[i][2].dim for i, _ in pairs)
    H = np.zeros((rows, idx.size))
    nu = np.zeros(rows)
    R_all = np.zeros((rows, rows))
    r = 0
    for i, lm in pairs:
        z, R, model = observations[i]
        inn = filt.innovation(lm, z, R, model)
        m = model.dim
        H[r : r + m, :3] = inn.H_r
        H[r : r + m, col[lm] : col[lm] + m] = inn.H_l
        nu[r : r + m] = inn.nu
        R_all[r : r + m, r : r + m] = R
        r += m
    S = H @ filt.cov_block(idx) @ H.T + R_all
    try:
        chol = np.linalg.cholesky(0.5 * (S + S.T))
    except np.linalg.LinAlgError:
        return math.inf
    w = solve_triangular(chol, nu, lower=True, check_finite=False)
    return float(w @ w)


class _JCBB:
    """Branch and bound over the pairings, with the joint NIS grown by Cholesky updates.

    For a hypothesis with stacked innovation covariance ``S_H = L Lᵀ`` and whitened
    innovation ``w = L⁻¹ nu_H``, adding a pairing with cross-covariance ``C`` and block
    ``S_pp`` gives ``B = L⁻¹ C``, ``L_pp = chol(S_pp - Bᵀ B)``, ``w_p = L_pp⁻¹ (nu_p - Bᵀ w)``
    and ``d2 += |w_p|²`` — O(k² m) per node instead of refactoring the joint S.
    """

    def __init__(self, filt, observations, cands, d2, innovations, gate_assoc):
        self.n_obs = len(observations)
        # Individually compatible pairs, per observation, closest first.
        self.options: list[list[int]] = [[] for _ in range(self.n_obs)]
        pair_obs, pair_lm, pair_dim = [], [], []
        for i, (_, _, model) in enumerate(observations):
            gate = chi2_gate(gate_assoc, model.dim)
            for j in np.argsort(d2[i], kind="stable"):
                if d2[i, j] <= gate:
                    self.options[i].append(len(pair_obs))
                    pair_obs.append(i)
                    pair_lm.append(int(j))
                    pair_dim.append(model.dim)
        self.pair_obs, self.pair_lm = pair_obs, pair_lm
        self.gate_assoc = gate_assoc
        # (pairings, joint d2, chosen pairs) of the best hypothesis so far.
        self.best: tuple[int, float, list[int]] = (0, math.inf, [])
        self.nodes = 0
        n_pairs = len(pair_obs)
        # Remaining observations that could still be paired, from index i on.
        self.reachable = np.zeros(self.n_obs + 1, dtype=int)
        for i in range(self.n_obs - 1, -1, -1):
            self.reachable[i] = self.reachable[i + 1] + (1 if self.options[i] else 0)
        if n_pairs == 0:
            return
        lms = list(dict.fromkeys(pair_lm))
        layout = filt.layout
        idx = layout.indices([cands[j] for j in lms], robot=True)
        col, c = {}, 3
        for j in lms:
            col[j] = c
            c += layout.dim_of(cands[j])
        self.rows = []
        r = 0
        for m in pair_dim:
            self.rows.append(np.arange(r, r + m))
            r += m
        H = np.zeros((r, idx.size))
        self.nu = []
        self.R = []
        for p in range(n_pairs):
            i, j = pair_obs[p], pair_lm[p]
            inn = innovations[i, j]
            rr = self.rows[p]
            H[rr, :3] = inn.H_r
            H[rr, col[j] : col[j] + pair_dim[p]] = inn.H_l
            self.nu.append(inn.nu)
            self.R.append(np.asarray(observations[i][1], dtype=float))
        # Gram matrix of every pairing against every other: HP Hᵀ without R.
        self.G = H @ filt.cov_block(idx) @ H.T

    def extend(self, chosen_rows, L, w, p):
        rp = self.rows[p]
        s_pp = self.G[np.ix_(rp, rp)] + self.R[p]
        if L is None:
            try:
                l_pp = np.linalg.cholesky(s_pp)
            except np.linalg.LinAlgError:
                return None
            w_p = solve_triangular(l_pp, self.nu[p], lower=True, check_finite=False)
            return rp, l_pp, w_p, float(w_p @ w_p)
        C = self.G[np.ix_(chosen_rows, rp)]
        B = solve_triangular(L, C, lower=True, check_finite=False)
        try:
            l_pp = np.linalg.cholesky(s_pp - B.T @ B)
        except np.linalg.LinAlgError:
            return None
        w_p = solve_triangular(l_pp, self.nu[p] - B.T @ w, lower=True, check_finite=False)
        k, m = L.shape[0], rp.size
        L_new = np.zeros((k + m, k + m))
        L_new[:k, :k] = L
        L_new[k:, :k] = B.T
        L_new[k:, k:] = l_pp
        return (
            np.concatenate([chosen_rows, rp]),
            L_new,
            np.concatenate([w, w_p]),
            float(w_p @ w_p),
        )

    def search(self, i, chosen, used, rows, L, w, d2, dof):
        self.nodes += 1
        n_paired = len(chosen)
        best_n, best_d2, _ = self.best
        bound = n_paired + self.reachable[i]
        if bound < best_n or (bound == best_n and d2 >= best_d2):
            return
        if i == self.n_obs:
            if n_paired > best_n or (n_paired == best_n and d2 < best_d2):
                self.best = (n_paired, d2, list(chosen))
            return
        for p in self.options[i]:
            j = self.pair_lm[p]
            if j in used:
                continue
            ext = self.extend(rows, L, w, p)
            if ext is None:
                continue
            new_rows, new_L, new_w, inc = ext
            new_dof = dof + self.rows[p].size
            if d2 + inc > chi2_gate(self.gate_assoc, new_dof):
                continue
            chosen.append(p)
            used.add(j)
            self.search(i + 1, chosen, used, new_rows, new_L, new_w, d2 + inc, new_dof)
            chosen.pop()
            used.discard(j)
        # Leave observation i unpaired (a spurious feature or a new landmark).
        self.search(i + 1, chosen, used, rows, L, w, d2, dof)


def jcbb(
    filt: EkfFilter,
    observations: Sequence[Observation],
    candidate_ids: Sequence[int],
    gate_assoc: float = 0.99,
    gate_new: float = 0.9999,
) -> list[Decision]:
    """Joint Compatibility Branch and Bound (Neira & Tardós, IEEE T-RA 2001).

    Finds the hypothesis (each observation paired with at most one landmark, each landmark
    with at most one observation) with the most pairings whose *joint* innovation passes
    the χ² gate for its total degrees of freedom, ties broken by the smallest joint d².
    Only individually compatible pairs are branched on, and a branch is cut as soon as it
    cannot beat the best hypothesis found so far. The correlations between the innovations
    (through the robot pose and the landmark cross-covariances) are what let it reject a
    pairing that each observation alone would accept.

    Parameters
    ----------
    filt : EkfFilter
    observations : sequence of ``(z, R, model)``
    candidate_ids : sequence of int
    gate_assoc, gate_new : float — χ² quantiles, as in :func:`nearest_neighbour`.

    Returns
    -------
    list of Decision, one per observation, in order; a match's ``d2`` is its individual
    squared distance. Unpaired observations are ``"new"`` or ``"ambiguous"`` by their
    smallest individual distance.
    """
    cands = list(candidate_ids)
    d2, innovations = _individual(filt, observations, cands)
    search = _JCBB(filt, observations, cands, d2, innovations, gate_assoc)
    if search.pair_obs:
        search.search(0, [], set(), np.zeros(0, dtype=int), None, np.zeros(0), 0.0, 0)
    out: dict[int, Decision] = {}
    for p in search.best[2]:
        i, j = search.pair_obs[p], search.pair_lm[p]
        out[i] = Decision(i, "match", cands[j], float(d2[i, j]))
    return [
        out[i] if i in out else _unmatched(i, d2[i], gate_new, obs[2].dim)
        for i, obs in enumerate(observations)
    ]


# --------------------------------------------------------------------------- tentatives


@dataclass
class Tentative:
    """A landmark candidate not yet in the filter, in world coordinates.

    Attributes
    ----------
    tid : int — id within the tentative list.
    kind : str
    mean : (m,) float — world landmark from the latest sighting (inverse model).
    cov : (m, m) float — its covariance, pose uncertainty included.
    sightings : int — frames in which it was seen.
    last_frame : int — frame of the latest sighting.
    observation : (z, R, model) — the latest sighting.
    """

    tid: int
    kind: str
    mean: np.ndarray
    cov: np.ndarray
    sightings: int
    last_frame: int
    observation: Observation = field(repr=False)


@dataclass(frozen=True)
class Promotion:
    """A tentative landmark seen often enough: augment the filter with ``z, R, model``.

    ``z`` is the latest sighting, made from the current pose.
    """

    z: np.ndarray
    R: np.ndarray
    model: MeasurementModel
    sightings: int
    tentative_id: int
    mean: np.ndarray


class TentativeList:
    """Landmark candidates waiting for ``promote_after`` sightings before entering the map.

    Call :meth:`step` once per frame with that frame's unmatched (``"new"``) observations
    and the filter's current pose estimate. Each observation is placed in the world with
    the inverse observation model, with covariance ``G_r P_rr G_rᵀ + G_z R G_zᵀ``, and
    associated to the tentatives of its kind by the Mahalanobis gate (each tentative at
    most once per frame, closest first). A tentative keeps its latest sighting (not a
    fused one: the pose errors of successive sightings are correlated, and fusing them as
    independent would make the gate too tight). It is promoted when seen
    ``promote_after`` times and dropped when ``drop_after`` steps pass without a sighting.

    Parameters
    ----------
    promote_after : int — N.
    drop_after : int — steps (calls of :meth:`step`) unseen before a tentative is dropped.
    gate : float — χ² quantile of the association gate.
    """

    def __init__(self, *, promote_after: int, drop_after: int, gate: float):
        if promote_after < 1 or drop_after < 1:
            raise EKFError(
                f"promote_after and drop_after must be >= 1, got {promote_after}, {drop_after}"
            )
        self.promote_after = int(promote_after)
        self.drop_after = int(drop_after)
        self.gate = float(gate)
        self.frame = 0
        self.tentatives: list[Tentative] = []
        self.n_promoted = 0
        self.n_dropped = 0
        self._next_tid = 0

    def __len__(self) -> int:
        return len(self.tentatives)

    def step(self, pose, pose_cov, observations: Sequence[Observation]) -> list[Promotion]:
        """Advance one frame: associate, count, promote and drop.

        Parameters
        ----------
        pose : (3,) float — the filter's current robot pose.
        pose_cov : (3, 3) float — its covariance.
        observations : sequence of ``(z, R, model)`` — this frame's observations that
            matched no map landmark.

        Returns
        -------
        list of Promotion, to be added with ``EkfFilter.augment(p.z, p.R, p.model)``.
        """
        self.frame += 1
        pose = np.asarray(pose, dtype=float)
        pose_cov = np.asarray(pose_cov, dtype=float)
        placed = []
        for z, R, model in observations:
            R = np.asarray(R, dtype=float)
            lm, g_r, g_z = model.inverse_linearize(pose, z)
            lm, J = model.canonical(lm)
            if J is not None:
                g_r, g_z = J @ g_r, J @ g_z
            cov = g_r @ pose_cov @ g_r.T + g_z @ R @ g_z.T
            placed.append((lm, 0.5 * (cov + cov.T)))
        pairs = []
        # Per model (kind and mount): the tentatives of its kind the sensor can see at all.
        visible: dict[tuple, list[int]] = {}
        for i, ((lm, cov), (_, _, model)) in enumerate(zip(placed, observations, strict=True)):
            gate = chi2_gate(self.gate, model.dim)
            key = (model.kind, model.mount)
            if key not in visible:
                own = [j for j, t in enumerate(self.tentatives) if t.kind == model.kind]
                seen = model.facing(pose, [self.tentatives[j].mean for j in own]) if own else []
                visible[key] = [j for j, ok in zip(own, seen, strict=True) if ok]
            for t_index in visible[key]:
                t = self.tentatives[t_index]
                r = model.landmark_residual(lm, t.mean)
                try:
                    d2 = float(r @ np.linalg.solve(cov + t.cov, r))
                except np.linalg.LinAlgError:
                    continue
                if d2 <= gate:
                    pairs.append((d2, i, t_index))
        pairs.sort()
        taken_obs: set[int] = set()
        taken_t: set[int] = set()
        for _, i, t_index in pairs:
            if i in taken_obs or t_index in taken_t:
                continue
            taken_obs.add(i)
            taken_t.add(t_index)
            t = self.tentatives[t_index]
            t.mean, t.cov = placed[i]
            t.sightings += 1
            t.last_frame = self.frame
            t.observation = observations[i]
        for i, obs in enumerate(observations):
            if i not in taken_obs:
                lm, cov = placed[i]
                self.tentatives.append(
                    Tentative(self._next_tid, obs[2].kind, lm, cov, 1, self.frame, obs)
                )
                self._next_tid += 1
        promotions = []
        keep = []
        for t in self.tentatives:
            if t.sightings >= self.promote_after:
                z, R, model = t.observation
                promotions.append(
                    Promotion(
                        np.asarray(z, dtype=float),
                        np.asarray(R, dtype=float),
                        model,
                        t.sightings,
                        t.tid,
                        t.mean,
                    )
                )
            elif self.frame - t.last_frame >= self.drop_after:
                self.n_dropped += 1
            else:
                keep.append(t)
        self.n_promoted += len(promotions)
        self.tentatives = keep
        return promotions
