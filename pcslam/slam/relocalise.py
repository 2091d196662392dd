"""The second pass: every pose of a run re-estimated against its final, fixed map."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from pcslam import PcslamError
from pcslam.config import PcslamConfig, override
from pcslam.slam.loop import SlamLoop
from pcslam.slam.result import SlamResult
from pcslam.types import Frame


def relocalise(
    cfg: PcslamConfig,
    frames: Iterable[Frame],
    extrinsics: dict[str, np.ndarray],
    result: SlamResult,
    *,
    total: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """Re-estimate every pose of a run against its final landmark map (a second pass).

    The online filter never revises its past poses: the first stretch of a route was
    placed while the map was young and uncertain. This pass runs the same deskewing,
    feature extraction, odometry (``slam.odometry``) and association over the frames
    again (replaying the motion inputs and observations the online run kept in
    :attr:`SlamResult.inputs`, when it has them: the same inputs, without matching and
    extracting twice), from the same start pose, with the map of ``result`` fixed (see
    :class:`FixedMapFilter`: landmarks keep their final means and covariances and are not
    updated, no landmark is added). Ground truth is never used: ``association: known``
    falls back to nearest neighbour.

    Parameters
    ----------
    cfg : PcslamConfig — the configuration of the run that produced ``result``.
    frames : iterable of Frame — the same frames, in the same order.
    extrinsics : dict of (4, 4) float — sensor frames in the base frame.
    result : SlamResult — the online run; its ``landmarks`` are the map.
    total : int, optional — number of frames, for ``progress``.
    progress : callable ``(done, total)``, optional

    Returns
    -------
    (k, 3) float — relocalised poses ``(x, y, theta)`` (m, m, rad), one per frame, at
    the stamps ``result.stamps``.

    Raises
    ------
    PcslamError
        When the frames are not those of ``result`` (other count or stamps).
    """
    if cfg.experimental.slam.association.known:
        # the fixed map's ids are not the world's: by the gates (slam.association)
        cfg = override(cfg, experimental={"slam": {"association": {"known": False}}})
    slam = SlamLoop.from_config(cfg, extrinsics)
    replay = result.inputs if result.inputs and len(result.inputs) == result.stamps.size else None
    second = slam.run(
        frames, total=total, progress=progress, fixed_map=result.landmarks, replay=replay
    )
    if second.stamps.shape != result.stamps.shape or not np.array_equal(
        second.stamps, result.stamps
    ):
        raise PcslamError(
            f"relocalise got {second.stamps.size} frames whose stamps differ from the "
            f"{result.stamps.size} of the SLAM result: pass the frames the result came from."
        )
    return second.poses
