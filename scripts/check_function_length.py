"""Fail when a function in pcslam/ runs over the limit of code lines, unless allowed.

A function's length is its lines that hold code, from ``def`` to its end (nested
functions included): blank lines, comment lines and docstrings do not count, so
explaining a function never pushes it over. A longer function is split into named steps,
or listed in the allow-list file (``scripts/function_length_allow.txt``) with a note:
``being split elsewhere`` (work in progress on another branch) or ``reason in
docstring`` (the function says why it is one piece; it must then have a docstring). An
entry whose function is gone or back under the limit fails too, so the list only shrinks.

    python scripts/check_function_length.py            # exit 1 and a list if any fails
    python scripts/check_function_length.py --show 60  # every function over 60 lines
"""

from __future__ import annotations

import argparse
import ast
import io
import sys
import tokenize
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LIMIT = 80
ALLOW = REPO / "scripts" / "function_length_allow.txt"
NOTES = ("being split elsewhere", "reason in docstring")

_NOT_CODE = {
    tokenize.COMMENT,
    tokenize.NL,
    tokenize.NEWLINE,
    tokenize.INDENT,
    tokenize.DEDENT,
    tokenize.ENDMARKER,
}


def _code_lines(source: str) -> set[int]:
    """Line numbers holding at least one token that is not a comment or layout."""
    lines: set[int] = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type not in _NOT_CODE:
            lines.update(range(tok.start[0], tok.end[0] + 1))
    return lines


def _docstring_lines(tree: ast.AST) -> set[int]:
    """Line numbers of every module, class and function docstring."""
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            first = node.body[0] if node.body else None
            if (
                isinstance(first, ast.Expr)
                and isinstance(first.value, ast.Constant)
                and isinstance(first.value.value, str)
            ):
                lines.update(range(first.lineno, first.end_lineno + 1))
    return lines


def function_lengths(path: Path, root: Path) -> list[tuple[str, int, bool]]:
    """``(path::qualname, code lines, has a docstring)`` of every function in a file."""
    source = path.read_text(encoding="utf-8")
    tree = ast.parse(source, filename=str(path))
    counted = _code_lines(source) - _docstring_lines(tree)
    name = path.relative_to(root).as_posix()
    out: list[tuple[str, int, bool]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                qualname = prefix + child.name
                span = range(child.lineno, child.end_lineno + 1)
                length = sum(1 for line in span if line in counted)
                out.append((f"{name}::{qualname}", length, ast.get_docstring(child) is not None))
                visit(child, qualname + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)

    visit(tree, "")
    return out


def read_allow(path: Path) -> dict[str, str]:
    """The allow-list: ``path::qualname  note`` a line, ``#`` comments."""
    allowed: dict[str, str] = {}
    if not path.exists():
        return allowed
    for number, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, _, note = line.partition(" ")
        note = note.strip()
        if note not in NOTES:
            raise SystemExit(
                f"{path}:{number}: note {note!r} for {key}: use one of {', '.join(NOTES)}"
            )
        allowed[key] = note
    return allowed


def check(root: Path, package: str, limit: int, allow: Path) -> list[str]:
    """Every problem found: a long function not allowed, or a stale allow-list entry."""
    lengths = {}
    for path in sorted((root / package).rglob("*.py")):
        for key, length, documented in function_lengths(path, root):
            lengths[key] = (length, documented)
    allowed = read_allow(allow)
    problems = []
    for key, (length, documented) in lengths.items():
        if length <= limit:
            continue
        note = allowed.get(key)
        if note is None:
            problems.append(
                f"{key}: {length} code lines (limit {limit}): split it into named steps, "
                f"or give the reason in its docstring and list it in {allow.name}"
            )
        elif note == "reason in docstring" and not documented:
            problems.append(f"{key}: listed with 'reason in docstring' but has no docstring")
    for key in allowed:
        if key not in lengths:
            problems.append(f"{key}: in {allow.name} but no such function: remove the entry")
        elif lengths[key][0] <= limit:
            problems.append(
                f"{key}: in {allow.name} but {lengths[key][0]} code lines now "
                f"(limit {limit}): remove the entry"
            )
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--root", type=Path, default=REPO, help="repository root")
    parser.add_argument("--package", default="pcslam", help="folder under the root to scan")
    parser.add_argument("--limit", type=int, default=LIMIT, help="code lines allowed")
    parser.add_argument("--allow", type=Path, default=ALLOW, help="allow-list file")
    parser.add_argument("--show", type=int, metavar="N", help="list functions over N lines")
    args = parser.parse_args(argv)
    if args.show is not None:
        rows = [
            (length, key)
            for path in sorted((args.root / args.package).rglob("*.py"))
            for key, length, _ in function_lengths(path, args.root)
            if length > args.show
        ]
        for length, key in sorted(rows, reverse=True):
            print(f"{length:5d}  {key}")
        return 0
    problems = check(args.root, args.package, args.limit, args.allow)
    for problem in problems:
        print(problem)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
