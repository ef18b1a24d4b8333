"""Atomic writes for the commands: a file (a temporary file beside it, then ``os.replace``) or a whole folder
(:class:`FolderReplacement`: a staging folder beside it, swapped into place under a lock).

A reader sees either the previous file or folder or the complete new one, never a half-written result or a mix.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path in ``path``'s folder (same suffix); on success it replaces ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json_atomic(path: Path, data: object) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically."""
    write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def _umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


class OutputError(Exception):
    """An output folder cannot be written; the message is one line naming the folder and the fix."""


class FolderReplacement:
    """Writes a folder as a whole: files go into a hidden staging folder beside ``target``, which replaces
    ``target`` in one step at :meth:`commit` (an atomic exchange where the file system has one, else two
    renames), so a reader sees the old folder or the new one, never a mix.

    Opening it checks, before any work, that the folder can be written and holds only files named in ``known``
    (a folder of other files is never replaced), and takes a lock beside it: a second writer of the same folder
    is refused. Staging folders left by killed runs are removed (listed in :attr:`removed`). Closing without a
    commit removes the staging folder and leaves ``target`` as it was. Use it as a context manager.
    """

    def __init__(self, target: Path, known: frozenset[str], fix: str) -> None:
        self.target = Path(target).absolute()
        self.fix = fix
        """What the user does about an unusable folder (the end of every error line)."""
        self.removed: list[Path] = []
        """Staging folders of killed runs that opening removed."""
        parent = self.target.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(f"{parent}: cannot create it ({err.strerror}); {fix}") from None
        self._lock = _lock(parent / f".{self.target.name}.lock", self.target, fix)
        try:
            self._check_contents(known)
            self._remove_stale()
            try:
                self.staging = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.partial-", dir=parent))
            except OSError as err:
                raise OutputError(f"{parent}: cannot write there ({err.strerror}); {fix}") from None
            os.chmod(self.staging, 0o777 & ~_umask())
        except BaseException:
            _unlock(*self._lock)
            raise

    def reserve(self, nbytes: int) -> None:
        """:class:`OutputError` unless the file system has ``nbytes`` free (the output's estimated size)."""
        free = shutil.disk_usage(self.staging).free
        if free < nbytes:
            raise OutputError(
                f"{self.target.parent}: {free / 2**20:.0f} MB free, the outputs need about {nbytes / 2**20:.0f} MB;"
                f" free some space or {self.fix}"
            )

    def commit(self, write: Callable[[Path], None]) -> None:
        """Run ``write(staging folder)``, then put the staging folder in ``target``'s place."""
        try:
            write(self.staging)
            if self.target.exists():
                if not _exchange(self.staging, self.target):
                    old = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.partial-", dir=self.target.parent))
                    os.replace(self.target, old / "old")
                    os.replace(self.staging, self.target)
                    self.staging = old
                shutil.rmtree(self.staging, ignore_errors=True)  # the old folder now
            else:
                os.replace(self.staging, self.target)
        except OSError as err:
            raise OutputError(f"{self.target}: could not write the outputs ({err.strerror}); {self.fix}") from None

    def close(self) -> None:
        """Remove what is left of the staging folder and release the lock."""
        if self.staging.exists():
            shutil.rmtree(self.staging, ignore_errors=True)
        _unlock(*self._lock)

    def __enter__(self) -> "FolderReplacement":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_contents(self, known: frozenset[str]) -> None:
        if not self.target.exists():
            return
        if not self.target.is_dir():
            raise OutputError(f"{self.target}: is a file, not a folder; {self.fix}")
        leftovers = tuple(f".{Path(name).stem}." for name in known)  # per-file temporaries of older writers
        foreign = sorted(p.name for p in self.target.iterdir() if p.name not in known and not p.name.startswith(leftovers))
        if foreign:
            names = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise OutputError(
                f"{self.target}: holds files that are not a count's ({names}), and a count replaces the whole"
                f" folder; {self.fix}"
            )

    def _remove_stale(self) -> None:
        for stale in sorted(self.target.parent.glob(f".{self.target.name}.partial-*")):
            shutil.rmtree(stale, ignore_errors=True)
            self.removed.append(stale)


def _lock(path: Path, target: Path, fix: str) -> tuple[int, Path]:
    """An exclusive lock on ``path`` (created; removed by :func:`_unlock`): (descriptor, path)."""
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as err:
            raise OutputError(f"{path.parent}: cannot write there ({err.strerror}); {fix}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutputError(f"{target}: another ns-cropcount is writing this folder; wait for it or {fix}") from None
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                return fd, path
        except FileNotFoundError:
            pass
        os.close(fd)  # the holder before us removed the file after we opened it: lock the new one


def _unlock(fd: int, path: Path) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    os.close(fd)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two folders in one step (Linux ``renameat2`` with ``RENAME_EXCHANGE``); False where not supported."""
    renameat2 = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if renameat2 is None:
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code))
