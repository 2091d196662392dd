"""Run folders: written whole under a temporary name, and described by ``run.json``.

A run (``pcslam run``, ``pcslam slam``) fills a temporary sibling of its folder
(:func:`pcslam.io.atomic.atomic_path`) and renames it into place once everything is
written, so a folder under the final name is always a complete run; one never mixes with
an earlier run's files. Its manifest, ``run.json``, is written last: status, pcslam
version, command, config hash, and every file with its size and SHA-256. While the run is
going, the temporary folder's ``run.json`` says ``running`` and names the stage.

Commands that add to a finished run in place (``pcslam mesh``, ``pcslam evaluate``) mark
it ``running`` while they write and ``complete`` (or ``failed``) after, with the files
hashed again, so a folder cut short by a kill is recognisable.

An existing folder is used only when it is empty, or replaced when its ``run.json`` is
ours and the caller says ``overwrite`` (and it holds nothing the manifest does not list).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pcslam import OutputError, __version__
from pcslam.io.atomic import atomic_path, write_text

#: The manifest's file name.
MANIFEST = "run.json"
#: ``format`` of our manifests: what makes a folder one pcslam may replace.
FORMAT = "pcslam-run"
FORMAT_VERSION = 1


def read_manifest(folder: str | os.PathLike) -> dict[str, Any] | None:
    """``folder``'s ``run.json`` if it is one of ours, else None (absent, unreadable or
    someone else's file of that name)."""
    path = Path(folder) / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        return None
    return data


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def describe_files(folder: Path, names) -> dict[str, dict[str, Any]]:
    """``{relative name: {"bytes", "sha256"}}`` of the files ``names`` (relative to
    ``folder``) that exist, in sorted order."""
    out = {}
    for name in sorted(set(names)):
        p = folder / name
        if p.is_file():
            out[name] = {"bytes": p.stat().st_size, "sha256": _sha256(p)}
    return out


def _all_files(folder: Path) -> list[str]:
    names = []
    for root, _, files in os.walk(folder):
        rel = Path(root).relative_to(folder)
        names += [(rel / f).as_posix() for f in files]
    return [n for n in names if n != MANIFEST]


def unlisted(folder: Path, manifest: dict[str, Any]) -> list[str]:
    """The files in ``folder`` that its manifest does not list (someone else's)."""
    listed = set(manifest.get("files") or {})
    return sorted(n for n in _all_files(folder) if n not in listed)


def verify(folder: str | os.PathLike) -> list[str]:
    """What is wrong with a run folder, by its manifest (empty when it is complete and
    every listed file has its recorded size and hash)."""
    folder = Path(folder)
    m = read_manifest(folder)
    if m is None:
        return [f"{folder}: no {MANIFEST} of pcslam"]
    problems = []
    if m.get("status") != "complete":
        problems.append(f"status {m.get('status')!r} (stage {m.get('stage')!r})")
    for name, want in (m.get("files") or {}).items():
        p = folder / name
        if not p.is_file():
            problems.append(f"{name}: missing")
        elif p.stat().st_size != want.get("bytes") or _sha256(p) != want.get("sha256"):
            problems.append(f"{name}: changed since the run")
    return problems


def _write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    write_text(folder / MANIFEST, json.dumps(manifest, indent=1) + "\n")


class RunFolder:
    """The folder of one run, written under a temporary name (a context manager).

    Parameters
    ----------
    final : the run folder to produce.
    overwrite : replace an existing run folder of ours (else it is refused).
    unique : ``final`` is a default name: if it is taken, ``final-2``, ``final-3`` ... is
        used instead (reserved atomically, so two runs started in the same second never
        share one); :attr:`final` is the one chosen.
    command : the command line, recorded in the manifest.
    what : the command, for the messages.

    Attributes
    ----------
    path : the temporary folder the run writes into (created on entry).
    final : the folder it becomes when the ``with`` block ends without an exception; on
        one, nothing is left under ``final`` (an existing folder stays as it was).
    info : extra manifest fields (``dataset``, ``world``, ``report`` ...) set by the run.
    """

    def __init__(
        self,
        final: str | os.PathLike,
        *,
        overwrite: bool = False,
        unique: bool = False,
        command: list[str] | None = None,
        what: str = "pcslam run",
    ) -> None:
        self.final = Path(final)
        if self.final.name in ("", ".."):
            self.final = self.final.resolve()  # ("-o ." names the folder by its own name)
        self.overwrite, self.unique, self.what = overwrite, unique, what
        self.command = None if command is None else [str(c) for c in command]
        self.info: dict[str, Any] = {}
        self.path: Path = self.final
        self._stack = contextlib.ExitStack()

    def _may_replace(self, folder: Path) -> bool:
        manifest = read_manifest(folder)
        if manifest is None:
            raise OutputError(
                f"{folder}: a folder without pcslam's {MANIFEST} is there, so {self.what} "
                "does not replace it (also not with --overwrite: only run folders pcslam "
                "wrote are, and ones from before run.json count as not ours). Choose "
                "another output folder, or move it away."
            )
        if not self.overwrite:
            raise OutputError(
                f"{folder}: holds an earlier run ({MANIFEST}); pass --overwrite to replace "
                "it, or choose another output folder."
            )
        extra = unlisted(folder, manifest)
        if extra:
            shown = ", ".join(extra[:3]) + (", ..." if len(extra) > 3 else "")
            raise OutputError(
                f"{folder}: holds {shown}, which the run there did not write; it is not "
                "replaced, even with --overwrite. Move those files out, or choose another "
                "output folder."
            )
        return True

    def _manifest(self, status: str, stage: str | None, files: dict | None) -> dict[str, Any]:
        config = self.path / "config.yaml"
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "status": status,
            "stage": stage,
            "pcslam_version": __version__,
            "command": self.command,
            "config_sha256": _sha256(config) if config.is_file() else None,
            **self.info,
            "files": files or {},
        }

    def __enter__(self) -> RunFolder:
        stem = self.final
        for i in range(1, 1000 if self.unique else 2):
            candidate = stem if i == 1 else stem.with_name(f"{stem.name}-{i}")
            cm = atomic_path(
                candidate,
                kind="folder",
                may_replace=self._may_replace,
                reserve=self.unique,
                what=self.what,
            )
            try:
                self.path = self._stack.enter_context(cm)
            except FileExistsError:
                continue
            self.final = candidate
            break
        else:
            raise OutputError(f"{stem}: no free run folder name; choose one with -o.")
        try:
            self.path.mkdir()
            self.stage(None)
        except BaseException:
            self._stack.__exit__(*sys.exc_info())
            raise
        return self

    def stage(self, name: str | None) -> None:
        """Record in the temporary folder's manifest that the run is at stage ``name``."""
        _write_manifest(self.path, self._manifest("running", name, None))

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                files = describe_files(self.path, _all_files(self.path))
                _write_manifest(self.path, self._manifest("complete", None, files))
            except BaseException:
                self._stack.__exit__(*sys.exc_info())
                raise
        # The temporary folder is renamed into place, or (on an exception) removed.
        return bool(self._stack.__exit__(exc_type, exc, tb))

    def final_path(self, path: Path) -> Path:
        """Where a file written under :attr:`path` ends up."""
        return self.final / Path(path).relative_to(self.path)


@contextlib.contextmanager
def updating(folder: str | os.PathLike, stage: str) -> Iterator[list[Path]]:
    """Mark a finished run folder ``running`` (at ``stage``) while a command adds to it.

    Yields a list for the paths the command writes; at the end the manifest lists them
    with every file it listed before, hashed again, and says ``complete``; an exception
    leaves it ``failed`` with the error. A folder without our manifest is left as it is.
    """
    folder = Path(folder)
    manifest = read_manifest(folder)
    written: list[Path] = []
    if manifest is None:
        yield written
        return
    _write_manifest(folder, {**manifest, "status": "running", "stage": stage})
    try:
        yield written
    except BaseException as exc:
        _write_manifest(folder, {**manifest, "status": "failed", "stage": stage, "error": str(exc)})
        raise
    names = list(manifest.get("files") or {})
    for p in written:
        with contextlib.suppress(ValueError):  # (a file written elsewhere is not listed)
            names.append(Path(p).resolve().relative_to(folder.resolve()).as_posix())
    config = folder / "config.yaml"
    manifest.update(
        status="complete",
        stage=None,
        config_sha256=_sha256(config) if config.is_file() else None,
        files=describe_files(folder, names),
    )
    manifest.pop("error", None)
    _write_manifest(folder, manifest)
