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

import argparse
import sys
from pathlib import Path

from pcslam import PcslamError
from pcslam.cli import print_run, progress_bars
from pcslam.config import load_config, override
from pcslam.pipeline import run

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
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="example: python scripts/demo_mine.py -o runs/mine --seed 1",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("-o", "--output", type=Path, default=Path("runs/demo_mine"))
    ap.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    ap.add_argument("--duration", type=float, default=None, help="robot seconds (default: all)")
    ap.add_argument("-c", "--config", type=Path, default=None, help="YAML config overrides")
    args = ap.parse_args(argv)
    try:
        cfg = override(
            load_config(args.config),
            top={"seed": args.seed},
            world={"name": "mine", "route": SERPENTINE},
            simulate={"duration": args.duration},
        )
        with progress_bars() as cb:
            result = run(cfg, args.output, cb)
    except PcslamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print_run(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
