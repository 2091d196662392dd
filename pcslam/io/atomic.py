"""Safe writes: produce under a temporary name, rename into place on success, and never
replace what is not of the kind being written.

An interrupted write therefore never leaves a half-written file (or bag / run folder)
under its final name, and a path the user named is only ever replaced by a product of the
same kind: a file by a file; a folder by a folder only when nothing in the old one is lost
that the new one does not rewrite, or when the caller recognises it as one of its own.

The temporary entry is a hidden folder beside the target,
``.NAME.pcslam-tmp-HOST-PID-RANDOM/``, holding the product under its final ``NAME`` (so
writers that name their contents after their own path, as a ROS 2 bag does, see the
final name). One a killed process left behind is removed by the next write in the same
folder: the entry names the host and process that made it, and only entries of this host
whose process is gone are touched.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import socket
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Literal

from pcslam import OutputError

#: Marks pcslam's temporary entries; nothing else is ever cleaned up.
TEMP_TAG = ".pcslam-tmp-"
#: Inside a temporary entry: the old folder while a folder is being swapped.
_OLD = ".pcslam-old"
#: Inside a temporary entry: the final name was reserved (created empty) for this write.
_RESERVED = ".pcslam-reserved"
_HOST = hashlib.sha1(socket.gethostname().encode("utf-8")).hexdigest()[:6]
_TEMP_RE = re.compile(
    r"^\.(?P<name>.+)" + re.escape(TEMP_TAG) + r"(?P<host>[0-9a-f]{6})-(?P<pid>\d+)-[0-9a-f]{8}$"
)

Kind = Literal["file", "folder"]
#: ``may_replace(existing_folder) -> bool``: the caller's test that a folder is its own.
Replaceable = Callable[[Path], bool]


def temp_entry(final: str | os.PathLike) -> Path:
    """A fresh name for the temporary entry of ``final`` (not created)."""
    final = Path(final)
    return final.with_name(f".{final.name}{TEMP_TAG}{_HOST}-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def clean_stale(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary entries that killed pcslam processes of this host left in
    ``folder``; returns what was removed.

    A folder swap cut between its two renames is completed: the finished product is moved
    to its final name (or, lacking one, the old folder back), so nothing is lost.
    """
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = _TEMP_RE.match(entry.name)
        if m is None or m["host"] != _HOST or _alive(int(m["pid"])):
            continue
        tmp, final = Path(entry.path), folder / m["name"]
        with contextlib.suppress(OSError):
            if tmp.is_dir() and not tmp.is_symlink():
                new, old = tmp / m["name"], tmp / _OLD
                if not (final.exists() or final.is_symlink()):
                    if old.exists() and new.exists():
                        os.replace(new, final)
                    elif old.exists():
                        os.replace(old, final)
                if (tmp / _RESERVED).exists() and final.is_dir() and not final.is_symlink():
                    with contextlib.suppress(OSError):
                        final.rmdir()  # only ever succeeds on the empty reservation
                shutil.rmtree(tmp)
            else:
                tmp.unlink()
            removed.append(tmp)
    return removed


def _is_dir(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink()


def _nearest_existing(path: Path) -> Path:
    p = path
    while not (p.exists() or p.is_symlink()):
        if p.parent == p:
            break
        p = p.parent
    return p


def check_target(
    final: str | os.PathLike,
    *,
    kind: Kind | None = None,
    may_replace: Replaceable | None = None,
    what: str = "pcslam",
) -> Path:
    """Raise :class:`~pcslam.OutputError` unless ``final`` can be written (before any work).

    The nearest existing ancestor must be a writable folder (probed by creating and
    removing a temporary file: permission bits do not tell, e.g. under ``/proc`` or on a
    read-only mount). An existing ``final`` must be of ``kind`` (when given): a file may
    be replaced by a file; an existing folder only when it is empty or ``may_replace``
    accepts it.

    Parameters
    ----------
    final : the file or folder to be written.
    kind : ``"file"``, ``"folder"`` or None (not known yet: only the location and, with
        ``may_replace``, an existing folder are checked).
    may_replace : the caller's test that an existing folder is one it may replace.
    what : the command or product, for the messages.
    """
    final = Path(final)
    anc = _nearest_existing(final.parent)
    if not anc.is_dir():
        raise OutputError(
            f"{final}: {anc} is a file, not a folder, so nothing can be written under it; "
            "choose an output path inside a folder."
        )
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{final.name[:40]}{TEMP_TAG}probe-", dir=anc)
    except OSError as exc:
        raise OutputError(
            f"{final}: cannot write in {anc} ({exc.strerror or exc}); choose a writable "
            "output location."
        ) from None
    os.close(fd)
    os.unlink(probe)
    if not (final.exists() or final.is_symlink()):
        return final
    if final.is_symlink() and kind == "folder":
        raise OutputError(
            f"{final}: is a symbolic link; {what} writes a folder there and does not "
            "replace links. Name the folder itself, or another path."
        )
    if _is_dir(final):
        if kind == "file":
            raise OutputError(
                f"{final}: is a folder; {what} writes a file there and never replaces a "
                "folder. Name a file (inside the folder, or elsewhere)."
            )
        if not any(final.iterdir()) or (may_replace is None and kind is None):
            return final  # (with neither known, the end of the write decides)
        if may_replace is None or not may_replace(final):
            raise OutputError(
                f"{final}: a folder that {what} did not write is there, and it is not "
                "replaced. Choose another output path, or move the folder away."
            )
    elif kind == "folder":
        raise OutputError(
            f"{final}: is a file; {what} writes a folder there and never replaces a file "
            "with a folder. Choose another output path, or move the file away."
        )
    return final


def _entries(folder: Path) -> set[tuple[str, bool]]:
    """Every path below ``folder``, relative, with whether it is a folder."""
    out = set()
    for root, dirs, files in os.walk(folder):
        rel = Path(root).relative_to(folder)
        out |= {((rel / d).as_posix(), True) for d in dirs}
        out |= {((rel / f).as_posix(), False) for f in files}
    return out


def _swap_allowed(final: Path, tmp: Path, may_replace: Replaceable | None, what: str) -> None:
    """The end-of-write check: the product may take the place of what is at ``final``."""
    if not (final.exists() or final.is_symlink()):
        return
    if _is_dir(final) != _is_dir(tmp):
        check_target(final, kind="folder" if _is_dir(tmp) else "file", what=what)
    if not _is_dir(final) or not any(final.iterdir()):
        return
    if may_replace is not None:
        if not may_replace(final):
            check_target(final, kind="folder", may_replace=may_replace, what=what)
        return
    # Without the caller's own test: replacing may lose nothing the new folder does not
    # rewrite (e.g. a bag written again under its name).
    lost = sorted(p for p, _ in _entries(final) - _entries(tmp))
    if lost:
        shown = ", ".join(lost[:3]) + (", ..." if len(lost) > 3 else "")
        raise OutputError(
            f"{final}: the folder holds {shown}, which {what} did not write; it is not "
            "replaced. Choose another output path, or move the folder away."
        )


@contextlib.contextmanager
def atomic_path(
    final: str | os.PathLike,
    *,
    kind: Kind | None = None,
    may_replace: Replaceable | None = None,
    reserve: bool = False,
    what: str = "pcslam",
) -> Iterator[Path]:
    """Yield a temporary path named as ``final``; move it to ``final`` on success.

    Works for files and for folders (a ROS 2 bag, a run folder). The yielded path does not
    exist; the caller creates it. On an exception it is removed and ``final`` is left as
    it was. The target is checked (:func:`check_target`) before the caller's work and
    again before the rename: a file replaces a file; a folder replaces an empty folder,
    a folder ``may_replace`` accepts, or, without ``may_replace``, a folder whose every
    entry the new one rewrites. Anything else raises :class:`~pcslam.OutputError` and
    ``final`` is untouched.

    Parameters
    ----------
    final : path of the file or folder to produce.
    kind : ``"file"`` or ``"folder"`` when known, so a wrong kind fails before the work.
    may_replace : the caller's test that an existing folder at ``final`` is its own.
    reserve : create ``final`` as an empty folder first (``FileExistsError`` if anything
        is there), so concurrent writers never pick the same name; it is replaced at the
        end, or removed on failure (and by :func:`clean_stale` after a kill).
    what : the command or product, for the messages.
    """
    final = Path(final)
    if reserve and (final.exists() or final.is_symlink()):
        raise FileExistsError(final)
    check_target(final, kind=kind, may_replace=may_replace, what=what)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{final}: cannot create its folder ({exc.strerror or exc}).") from None
    clean_stale(final.parent)
    entry = temp_entry(final)
    entry.mkdir()
    reserved = False
    try:
        if reserve:
            (entry / _RESERVED).touch()
            final.mkdir()
            reserved = True
        tmp = entry / final.name
        yield tmp
        if not (tmp.exists() or tmp.is_symlink()):
            raise FileNotFoundError(f"{tmp}: the writer produced nothing")
        _swap_allowed(final, tmp, may_replace, what)
        if _is_dir(final) and any(final.iterdir()):
            # A full folder cannot be replaced in one step: move it aside first (into the
            # temporary entry, so a kill between the two renames is repaired by
            # clean_stale) so the final name is never half-filled.
            os.replace(final, entry / _OLD)
        os.replace(tmp, final)
        reserved = False
    finally:
        if reserved:
            with contextlib.suppress(OSError):
                final.rmdir()
        shutil.rmtree(entry, ignore_errors=True)


def write_text(final: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to the file ``final`` atomically and return the path."""
    with atomic_path(final, kind="file") as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(final)
