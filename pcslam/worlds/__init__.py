"""Interiors to drive through: procedural generators, bundled meshes, loading, validation.

``WORLDS`` is the explicit registry of generators, each ``NAME(seed=0, **params) -> World``
and deterministic for a seed. :func:`get_world` resolves a :class:`~pcslam.config.WorldConfig`
name (a spec YAML, a mesh file, a bundled world under ``meshes/`` or a generator) into a
validated :class:`World`.
"""

from pcslam.worlds.cave import cave, cave_layout
from pcslam.worlds.corridor import corridor_loop
from pcslam.worlds.hall import random_hall
from pcslam.worlds.loading import (
    bundled_dir,
    get_world,
    list_worlds,
    load_mesh,
    load_world_spec,
)
from pcslam.worlds.mine import mine
from pcslam.worlds.office import office
from pcslam.worlds.registry import DESCRIPTIONS, WORLDS
from pcslam.worlds.subt import cave_3way, cave_3way_route, tunnel_tiles
from pcslam.worlds.validate import validate_world
from pcslam.worlds.world import World

__all__ = [
    "DESCRIPTIONS",
    "WORLDS",
    "World",
    "bundled_dir",
    "cave",
    "cave_3way",
    "cave_3way_route",
    "cave_layout",
    "corridor_loop",
    "get_world",
    "list_worlds",
    "load_mesh",
    "load_world_spec",
    "mine",
    "office",
    "random_hall",
    "tunnel_tiles",
    "validate_world",
]
