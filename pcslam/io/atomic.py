"""Atomic writes: produce under a temporary name, rename into place on success.

An interrupted run therefore never leaves a half-written file (or bag folder) under its
final name.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(final: str | os.PathLike, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary sibling path of ``final``; rename it to ``final`` on success.

    Works for files and for folders (a ROS 2 bag is a folder). The temporary path does not
    exist when yielded; the caller creates it. On an exception it is removed and
    ``final`` is left untouched.

    Parameters
    ----------
    final : path of the file or folder to produce.
    overwrite : replace an existing ``final``; when False an existing one raises
        ``FileExistsError``.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        yield tmp
        if final.exists() or final.is_symlink():
            if not overwrite:
                raise FileExistsError(final)
            if final.is_dir() and not final.is_symlink():
                # A folder cannot be replaced in one step: move it aside first so the
                # final name is never half-filled.
                old = final.with_name(f".{final.name}.{uuid.uuid4().hex[:8]}.old")
                os.replace(final, old)
                os.replace(tmp, final)
                shutil.rmtree(old, ignore_errors=True)
                return
        os.replace(tmp, final)
    finally:
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists() or tmp.is_symlink():
            tmp.unlink()


def write_text(final: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``final`` atomically and return the path."""
    with atomic_path(final) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(final)
