#!/usr/bin/env python3
"""Indoor mapping demo: the bundled office, the whole pipeline, a report at the end.

Simulates the office loop (horizontal + vertical laser, drifting wheels), runs EKF-SLAM on
the recorded bag, builds the registered cloud, the occupancy grid and the surface mesh,
scores them against the office mesh and writes ``report.html``.

Examples
--------
    python scripts/demo_indoor.py                   # -> runs/demo_indoor/
    python scripts/demo_indoor.py -o /tmp/office --seed 3
    python scripts/demo_indoor.py --duration 60     # a quick look
"""

from __future__ import annotations

import sys
from pathlib import Path

from pcslam.cli import demo_main


def main(argv: list[str] | None = None) -> int:
    return demo_main(
        argv,
        doc=__doc__,
        world={"name": "office"},
        output=Path("runs/demo_indoor"),
        example="python scripts/demo_indoor.py -o runs/office --seed 1",
    )


if __name__ == "__main__":
    sys.exit(main())
