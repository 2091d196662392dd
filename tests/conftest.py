"""Shared fixtures (plain helpers are in helpers.py)."""

from __future__ import annotations

import pytest
from helpers import box_room_world

from pcslam.worlds.world import World


@pytest.fixture
def box_room() -> World:
    """The box room with its closed rectangular route."""
    return box_room_world()
