"""Atomic output files and the output set's manifest (docs/design.md "Output folder").

Every file is written under a temporary name in its destination folder, fsync'ed and renamed
over the destination with :func:`os.replace`. The rename replaces the destination *directory
entry*: a symlink at the destination is replaced by the new file, its target is never written.

A ``plan`` folder is written as a set (:class:`OutputSet`): all files are first written into a
fresh staging folder inside the output folder (same file system), then renamed into place one by
one, and ``manifest.json`` (the names, sizes and SHA-256 of the others) is written last. A write
that fails (disk full, interrupt) leaves the previous complete set untouched; a set whose files do
not match its manifest (a crash between renames, a file edited or truncated afterwards) is refused
by :func:`verify_set` (``upload``, ``review``). A folder without ``manifest.json`` (a mission file
written by QGroundControl) is not a set and is not checked.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import signal
import tempfile
from pathlib import Path
from typing import Iterator

from .errors import ScenarioError

MANIFEST = "manifest.json"


def _umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


_UMASK = _umask()
MANIFEST_FORMAT = "isac-mission output set"


class OutputSetMismatch(ScenarioError):
    """A file of an output set does not match its manifest (exit 2)."""


def _fsync_dir(d: Path) -> None:
    with contextlib.suppress(OSError):        # not every file system can fsync a folder
        fd = os.open(d, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _fsync_file(p: Path) -> None:
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success fsync it and rename it to ``path``.

    For writers that take a path (numpy, matplotlib, rerun). On an exception the temporary file
    is removed and ``path`` is left as it was.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    # keep the suffix: np.savez and savefig look at it
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.stem}.", suffix=f".tmp{dest.suffix}", dir=dest.parent)
    os.close(fd)
    tmp_p = Path(tmp)
    try:
        os.chmod(tmp_p, 0o666 & ~_UMASK)      # mkstemp makes 0600; a plain write would not
        yield tmp_p
        _fsync_file(tmp_p)
        os.replace(tmp_p, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_p.unlink()
        raise
    _fsync_dir(dest.parent)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary name, fsync, rename)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def safe_component(name: str, default: str = "scenario") -> str:
    """``name`` as one path component: separators and other unsafe characters become ``_``,
    leading dots are dropped (no ``..``, no hidden folder), at most 100 characters."""
    s = re.sub(r"[^A-Za-z0-9._+-]+", "_", name).lstrip(".")[:100]
    return s if s.strip("_") else default


def prepare_out_dir(out_dir: Path) -> Path:
    """Check (and create) an output folder before any work is done: exit 2 if it cannot be."""
    if out_dir.exists() and not out_dir.is_dir():
        raise ScenarioError(f"--out {out_dir}: exists and is not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out_dir}: cannot create the folder ({exc.strerror})") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise ScenarioError(f"--out {out_dir}: the folder is not writable")
    return out_dir


def read_manifest(directory: Path) -> dict | None:
    """The manifest of ``directory`` ({name: {"sha256", "bytes"}}), None when there is none."""
    p = directory / MANIFEST
    if not p.exists():
        return None
    hint = "re-run `isac-mission plan` into this folder"
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        files = doc["files"]
        if doc.get("format") != MANIFEST_FORMAT or not isinstance(files, dict) or not all(
                isinstance(v, dict) and isinstance(v.get("sha256"), str) for v in files.values()):
            raise ValueError
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        raise OutputSetMismatch(f"{p}: not a readable output manifest; {hint}") from None
    return files


def verify_set(directory: Path) -> bool:
    """Check every file named by ``directory``'s manifest (size, SHA-256).

    Returns False when there is no manifest (not an output set: nothing to check); raises
    :class:`OutputSetMismatch` naming the first file that is missing or differs.
    """
    files = read_manifest(directory)
    if files is None:
        return False
    hint = "re-run `isac-mission plan` into this folder"
    for name, entry in sorted(files.items()):
        p = directory / name
        if Path(name).name != name or not p.is_file():
            raise OutputSetMismatch(f"{p}: named by {directory / MANIFEST} but missing; {hint}")
        if p.stat().st_size != entry.get("bytes", p.stat().st_size) or sha256(p) != entry["sha256"]:
            raise OutputSetMismatch(f"{p}: does not match {directory / MANIFEST} (changed or "
                                    f"truncated since it was planned); {hint}")
    return True


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Hold SIGINT / SIGTERM while the renames run (a Ctrl-C then lands after the manifest)."""
    sigs = {signal.SIGINT, signal.SIGTERM}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, ValueError):     # pragma: no cover - not POSIX
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


class OutputSet:
    """Write a folder's files as one consistent set (see the module docstring).

    >>> with OutputSet(out_dir) as s:
    ...     sol.save(s.staging)                   # writers write into s.staging
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.staging: Path | None = None
        self.committed: list[Path] = []

    def __enter__(self) -> "OutputSet":
        self.directory.mkdir(parents=True, exist_ok=True)
        self.staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=self.directory))
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._commit()
        finally:
            shutil.rmtree(self.staging, ignore_errors=True)

    def _commit(self) -> None:
        assert self.staging is not None
        names = sorted(p.name for p in self.staging.iterdir() if p.is_file())
        if MANIFEST in names:
            raise ValueError(f"{MANIFEST} is written by OutputSet itself")
        entries = {}
        for name in names:
            p = self.staging / name
            _fsync_file(p)
            entries[name] = {"sha256": sha256(p), "bytes": p.stat().st_size}
        doc = {"format": MANIFEST_FORMAT, "version": 1, "files": entries}
        manifest = (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode()
        # the new manifest is complete on disk (under a temporary name) before anything moves
        fd, tmp = tempfile.mkstemp(prefix=".manifest.", suffix=".tmp", dir=self.directory)
        try:
            os.chmod(tmp, 0o666 & ~_UMASK)
            with os.fdopen(fd, "wb") as fh:
                fh.write(manifest)
                fh.flush()
                os.fsync(fh.fileno())
            try:
                old = set(read_manifest(self.directory) or {})
            except OutputSetMismatch:
                old = set()
            with _sigint_blocked():
                for name in names:
                    os.replace(self.staging / name, self.directory / name)
                _fsync_dir(self.directory)
                os.replace(tmp, self.directory / MANIFEST)
                _fsync_dir(self.directory)
                for name in old - set(names):      # the previous set's files the new one lacks
                    with contextlib.suppress(OSError):
                        (self.directory / name).unlink()
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        self.committed = [self.directory / n for n in names] + [self.directory / MANIFEST]
