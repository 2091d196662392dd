"""Shared fixtures: tiny worlds built in memory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from pcslam.worlds.world import World

#: Real data beside the checkout (absent on a user's fresh clone: tests skip).
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

ROOM = (10.0, 6.0, 3.0)  # x, y, z extent of the analytic room, centred on x, y; floor at 0


def box_room_mesh(size=ROOM) -> trimesh.Trimesh:
    """A closed box seen from inside: faces wound so normals point into the room."""
    room = trimesh.creation.box(size)
    room.apply_translation((0.0, 0.0, size[2] / 2))
    room.invert()
    return room


@pytest.fixture
def box_room() -> World:
    """10 x 6 x 3 m empty room, floor at z = 0, with a closed rectangular route."""
    route = np.array([[3.0, -1.5], [3.0, 1.5], [-3.0, 1.5], [-3.0, -1.5]])
    return World(
        name="box_room",
        mesh=box_room_mesh(),
        start=np.array([-3.0, -1.5, 0.0]),
        route=route,
        source={"generator": "test_box_room"},
    )
