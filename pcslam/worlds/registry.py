"""The registry of world generators: ``NAME -> generator(seed=0, **params) -> World``
and a line describing each (what ``pcslam worlds`` lists)."""

from pcslam.worlds.cave import cave
from pcslam.worlds.corridor import corridor_loop
from pcslam.worlds.hall import random_hall
from pcslam.worlds.mine import mine
from pcslam.worlds.office import office

WORLDS = {
    "office": office,
    "corridor_loop": corridor_loop,
    "mine": mine,
    "random": random_hall,
    "cave": cave,
}

DESCRIPTIONS = {
    "office": "30 x 20 m office floor: corridor ring, rooms with doors, pillared hall (126 m)",
    "corridor_loop": "80 x 12 m plain corridor ring, 2 m wide: degenerate for scan matching",
    "mine": "room-and-pillar mine: 4 x 3 rough rock pillars, 4.5 m drifts (175 m loop)",
    "random": "20 x 20 m hall with 15 random boxes and cylinders around a rounded loop",
    "cave": "natural rock: curved drifts 2-6 m wide, two loops, junctions, spurs (~350 m)",
}
