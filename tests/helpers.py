"""Plain helpers shared by the tests: tiny worlds built in memory, the SLAM settings.

Test modules import these (``from helpers import ...``); fixtures live in conftest.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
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


#: The box room's closed rectangular route (from the start at (-3, -1.5)).
ROOM_ROUTE = np.array([[3.0, -1.5], [3.0, 1.5], [-3.0, 1.5], [-3.0, -1.5]])


def box_room_world(route=ROOM_ROUTE) -> World:
    """10 x 6 x 3 m empty room, floor at z = 0, starting at (-3, -1.5) along ``route``."""
    return World(
        name="box_room",
        mesh=box_room_mesh(),
        start=np.array([-3.0, -1.5, 0.0]),
        route=np.asarray(route, dtype=float),
        source={"generator": "test_box_room"},
    )


def slam_settings(changes: dict | None = None, **sections):
    """The SLAM stage's settings (``auto`` resolved) of the default config with these
    changes (dotted keys or sections, as :func:`pcslam.config.override` takes them)."""
    from pcslam.config import PcslamConfig, SlamSettings, override

    return SlamSettings.resolve(override(PcslamConfig(), changes or {}, **sections))
