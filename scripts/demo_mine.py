#!/usr/bin/env python3
"""Mine mapping demo: a long drive (≥ 250 m) through the room-and-pillar mine.

The route runs a serpentine through every east-west drift and back up the west drift to
the start, so the robot passes every crosscut and closes the loop: 275 m, about seven
minutes of robot time. The whole pipeline runs on it and ends with ``report.html``; the
registered cloud is written as LAS for survey tools as well as PLY/PCD.

Examples
--------
    python scripts/demo_mine.py                     # -> runs/demo_mine/
    python scripts/demo_mine.py -o /tmp/mine --seed 2
    python scripts/demo_mine.py --duration 120      # the first part only
"""

from __future__ import annotations

import sys
from pathlib import Path

from pcslam.cli import demo_main

#: Drift centre lines of the bundled mine (meshes/mine.yaml): x = 2.25 ... 52.25 m,
#: y = 2.25, 14.75, 27.25, 39.75 m.
SERPENTINE = [
    (52.25, 2.25),
    (52.25, 14.75),
    (2.25, 14.75),
    (2.25, 27.25),
    (52.25, 27.25),
    (52.25, 39.75),
    (2.25, 39.75),
    (2.25, 2.25),
]


def main(argv: list[str] | None = None) -> int:
    return demo_main(
        argv,
        doc=__doc__,
        world={"name": "mine", "route": SERPENTINE},
        output=Path("runs/demo_mine"),
        example="python scripts/demo_mine.py -o runs/mine --seed 1",
    )


if __name__ == "__main__":
    sys.exit(main())
