"""No function in pcslam/ runs over the limit of code lines unless the allow-list says why
(scripts/check_function_length.py), and the checker itself counts what it claims to."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def checker():
    spec = importlib.util.spec_from_file_location(
        "check_function_length", REPO / "scripts" / "check_function_length.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_no_function_in_pcslam_is_too_long_unless_allowed(checker):
    problems = checker.check(REPO, "pcslam", checker.LIMIT, checker.ALLOW)
    assert problems == [], "\n".join(problems)


def _package(tmp_path: Path, body_lines: int, padding: str = "") -> Path:
    """A package ``pkg`` with one function ``f`` of ``body_lines`` statements after
    ``padding`` (docstrings, comments, blank lines), and a class method of two lines."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    body = "".join(f"    x{i} = {i}\n" for i in range(body_lines))
    (pkg / "mod.py").write_text(
        f"def f():\n{padding}{body}\n\nclass C:\n    def m(self):\n        return 1\n"
    )
    return tmp_path


def test_the_checker_counts_code_lines_only(checker, tmp_path):
    padding = '    """A docstring\n\n    over lines."""\n    # a comment\n\n'
    root = _package(tmp_path, 9, padding)
    lengths = {key: n for key, n, _ in checker.function_lengths(root / "pkg/mod.py", root)}
    assert lengths == {"pkg/mod.py::f": 10, "pkg/mod.py::C.m": 2}  # def line + 9


def test_the_checker_flags_a_long_function_and_a_stale_entry(checker, tmp_path):
    root = _package(tmp_path, 12)
    allow = tmp_path / "allow.txt"
    allow.write_text("")
    problems = checker.check(root, "pkg", 10, allow)
    assert len(problems) == 1 and problems[0].startswith("pkg/mod.py::f: 13 code lines")

    allow.write_text("pkg/mod.py::f  being split elsewhere\n")
    assert checker.check(root, "pkg", 10, allow) == []
    assert (
        checker.main(
            ["--root", str(root), "--package", "pkg", "--limit", "10", "--allow", str(allow)]
        )
        == 0
    )

    allow.write_text("pkg/mod.py::f  reason in docstring\n")  # f has no docstring
    assert "has no docstring" in checker.check(root, "pkg", 10, allow)[0]

    allow.write_text("pkg/mod.py::f  being split elsewhere\npkg/mod.py::C.m  reason in docstring\n")
    assert "C.m: in allow.txt but 2 code lines now" in checker.check(root, "pkg", 10, allow)[0]

    allow.write_text("pkg/mod.py::f  because\n")
    with pytest.raises(SystemExit, match="use one of"):
        checker.check(root, "pkg", 10, allow)
