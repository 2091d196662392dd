"""The layout's rules that a grep can check."""

from __future__ import annotations

import re
from pathlib import Path

TESTS = Path(__file__).parent


def test_tests_share_helpers_not_conftest():
    """Plain helpers live in tests/helpers.py; conftest.py holds fixtures, which pytest
    injects (importing it as a module runs it twice under two names)."""
    bad = [
        f"{p.name}:{i}"
        for p in sorted(TESTS.glob("*.py"))
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if re.match(r"\s*(from\s+(tests\.)?conftest\s+import|import\s+(tests\.)?conftest)", line)
    ]
    assert not bad, f"import from tests/helpers.py instead: {bad}"
