"""The benches' ``--set``: config overrides as dotted ``KEY=VALUE`` pairs, in the current
keys or an earlier version's (moved with a warning, as a config file's are).

    python scripts/bench/fusion.py --set experimental.scan_matching.cov_scale=1
"""

from __future__ import annotations

import argparse
import logging
from typing import Any


def add_set_option(parser: argparse.ArgumentParser, example: str) -> None:
    """The ``--set`` option on ``parser``; ``example`` is shown in its help."""
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help=f"config overrides (dotted keys, values read as YAML), e.g. {example}",
    )


def set_sections(items: list[str]) -> dict[str, Any]:
    """The ``--set`` items as nested sections for :func:`pcslam.config.override`, keys of
    an earlier version moved to their new places (each move printed as a warning)."""
    from pcslam.config import migrate, parse_assignments

    log = logging.getLogger("pcslam")
    if not log.handlers or all(isinstance(h, logging.NullHandler) for h in log.handlers):
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("warning: %(message)s"))
        log.addHandler(handler)
    return migrate(parse_assignments(items), "--set", "option")


def association_sections(name: str) -> dict[str, Any]:
    """The sections that make a run's association ``name``: nn, jcbb, or known (the
    ground-truth ablation, an experimental switch)."""
    known = {"slam": {"association": {"known": name == "known"}}}
    if name == "known":
        return {"experimental": known}
    return {"slam": {"association": name}, "experimental": known}
