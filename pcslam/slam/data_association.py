"""How a landmark step's observations meet the map: by the χ² gates (nearest neighbour
or JCBB, new landmarks through the tentative list), or by ground truth (the ablation
``experimental.slam.association.known``). Both give :class:`~pcslam.ekf.Decision` s, which the
loop's one update path applies (:meth:`pcslam.slam.loop.SlamRun.update`)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np

from pcslam.config import SlamSettings
from pcslam.ekf import Decision, EkfFilter, TentativeList, chi2_gate, jcbb, nearest_neighbour
from pcslam.geometry.lines import line_in_frame
from pcslam.geometry.se2 import compose, wrap_angle
from pcslam.slam.frontend import Observation
from pcslam.slam.record import Recorder, StepStats
from pcslam.types import Frame


class GatedAssociation:
    """``slam.association`` nn or jcbb: the observations against the filter's landmarks
    through the gates; the ones beyond every landmark's ``gate_new`` go to the tentative
    list, which promotes a landmark into the filter after ``promote_after`` sightings
    (none against a fixed map)."""

    #: Its matches are logged (their sightings, the map's provenance; and, applied, their
    #: innovations) and only an applied update counts.
    logs_sightings = True

    def __init__(self, cfg: SlamSettings, fixed_map: bool = False) -> None:
        self.cfg = cfg
        self.search = jcbb if cfg.slam.association == "jcbb" else nearest_neighbour
        self.tentative = TentativeList(
            promote_after=cfg.slam.promote_after,
            drop_after=cfg.association.tentative_drop_after,
            gate=cfg.association.gate,
        )
        self.fixed_map = fixed_map
        self.unmatched: list[Observation] = []

    def decisions(
        self,
        filt: EkfFilter,
        obs: Sequence[Observation],
        gated: Sequence[Observation],
        frame: Frame,
    ) -> list[Decision]:
        """The step's decisions, all made against the filter before any update."""
        self.unmatched = []
        gates = self.cfg.association
        return self.search(filt, gated, filt.landmark_ids, gates.gate, gates.gate_new)

    def new(self, filt: EkfFilter, i: int, gated: Observation, rec: Recorder) -> None:
        """Observation ``i`` is no landmark of the map: a tentative one."""
        self.unmatched.append(gated)

    def finish(self, filt: EkfFilter, stats: StepStats, rec: Recorder) -> None:
        """The step's tentatives promoted, and its gating told to the divergence
        monitor."""
        if not self.fixed_map:
            for p in self.tentative.step(filt.pose, filt.pose_cov, self.unmatched):
                lm_id = filt.augment(p.z, p.R, p.model)
                rec.times_seen[lm_id] = p.sightings
        # Only matches count as accepted: a diverged filter sees everything as new.
        filt.record_gating(stats.n_observed - stats.n_ambiguous, stats.n_matched)


class KnownAssociation:
    """``slam.association: known`` (an ablation): each observation's true identity, the
    nearest true wall line or pillar seen from the true pose. A true landmark seen for
    the first time enters the filter at once; one seen again is still gated (an
    observation the validation gate rejects is not applied, as nearest neighbour would
    not apply it).

    Parameters
    ----------
    truth_lines : (l, 2) float — the world's true lines ``(rho, alpha)``.
    truth_points : (p, 2) float or None — its true pillar centres.
    mount : (3,) float — the horizontal laser's planar mount.
    gate : float — ``experimental.slam.association.gate``.
    """

    #: This ablation's matches log no sightings and no innovations, and a skipped update
    #: counts too (as its own update path did before it was shared with the gates').
    logs_sightings = False

    def __init__(
        self, truth_lines: np.ndarray, truth_points: np.ndarray | None, mount, gate: float
    ) -> None:
        self.truth_lines = truth_lines
        self.truth_points = truth_points
        self.mount = mount
        self.gate = gate
        #: The filter's landmark of each true one: ``(kind, index) -> id``.
        self.ids: dict[tuple[str, int], int] = {}
        self._entering: dict[int, tuple[str, int]] = {}

    def decisions(
        self,
        filt: EkfFilter,
        obs: Sequence[Observation],
        gated: Sequence[Observation],
        frame: Frame,
    ) -> Iterator[Decision]:
        """The step's decisions, made one at a time as the loop asks: each against the
        filter as the previous ones' updates (and new landmarks) left it."""
        self._entering = {}
        for i, key in self.identities(obs, frame.truth.pose):
            if key is None:
                yield Decision(i, "ambiguous", None, math.inf)
            elif key not in self.ids:
                self._entering[i] = key
                yield Decision(i, "new", None, math.inf)
            else:
                lm_id = self.ids[key]
                d2 = filt.innovation(lm_id, *gated[i]).d2
                if d2 > chi2_gate(self.gate, obs[i][2].dim):
                    yield Decision(i, "ambiguous", None, d2)
                else:
                    yield Decision(i, "match", lm_id, d2)

    def new(self, filt: EkfFilter, i: int, gated: Observation, rec: Recorder) -> None:
        """Observation ``i`` is a true landmark the filter does not hold yet: it enters."""
        lm_id = filt.augment(*gated)
        self.ids[self._entering.pop(i)] = lm_id
        rec.times_seen[lm_id] = 1

    def finish(self, filt: EkfFilter, stats: StepStats, rec: Recorder) -> None:
        """Nothing: no tentatives, and the divergence monitor is for the gates' own
        decisions."""

    def identities(self, obs: Sequence[Observation], truth_pose) -> list[tuple[int, tuple | None]]:
        """Ground-truth identities: (observation index, ``(kind, true index)`` or None)."""
        out = []
        sensor = compose(truth_pose, self.mount)
        for i, (z, _, model) in enumerate(obs):
            # By kind, not identity: replayed observations carry another run's models.
            if model.kind == "line":
                best, best_d = None, math.inf
                for j, (rho, alpha) in enumerate(self.truth_lines):
                    r, a = line_in_frame(rho, alpha, sensor)
                    d = abs(r - z[0]) / 0.05 + abs(wrap_angle(a - z[1])) / np.radians(2.0)
                    if d < best_d:
                        best, best_d = j, d
                out.append((i, ("line", best) if best_d < 2.0 else None))
            else:
                pts = self.truth_points if self.truth_points is not None else np.zeros((0, 2))
                xy = compose(sensor, [z[0] * np.cos(z[1]), z[0] * np.sin(z[1]), 0.0])[:2]
                d = np.hypot(*(pts - xy).T) if len(pts) else np.array([])
                j = int(np.argmin(d)) if d.size else -1
                out.append((i, ("point", j) if d.size and d[j] < 0.2 else None))
        return out


#: What the loop associates with.
Association = GatedAssociation | KnownAssociation
