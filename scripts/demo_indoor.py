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

import argparse
import sys
from pathlib import Path

from pcslam import PcslamError
from pcslam.cli import print_run, progress_bars
from pcslam.config import load_config, override
from pcslam.pipeline import run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="example: python scripts/demo_indoor.py -o runs/office --seed 1",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("-o", "--output", type=Path, default=Path("runs/demo_indoor"))
    ap.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    ap.add_argument("--duration", type=float, default=None, help="robot seconds (default: loop)")
    ap.add_argument("-c", "--config", type=Path, default=None, help="YAML config overrides")
    args = ap.parse_args(argv)
    try:
        cfg = override(
            load_config(args.config),
            top={"seed": args.seed},
            world={"name": "office"},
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
