"""Atomic outputs: a file or folder appears complete or not at all.

Every stage output and every file a library function writes goes through here:

- :func:`atomic_dir` / :class:`AtomicDir`: a folder is written under a temporary name
  next to its target and swapped in with ``os.replace`` only when complete, so a
  killed stage leaves the previous output intact (a swap killed half-way is repaired
  by the next writer).
- :func:`atomic_file`: the same for one file (yields a temporary path to write to).
- :func:`atomic_write_text`, :func:`write_json`: the common cases of :func:`atomic_file`.
"""

from __future__ import annotations

import io
import json
import logging
import os
import re
import shutil
import tempfile
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_TMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<pid>\d+)-[^.]+$")


def _housekeep(target: Path) -> None:
    """Restore a backup left by a swap killed half-way; drop dead writers' temp dirs."""
    parent = target.parent
    if not parent.is_dir():
        return
    backups = []
    for p in parent.iterdir():
        m = _TMP_RE.match(p.name)
        if not m or m.group("name") != target.name:
            continue
        if _pid_alive(int(m.group("pid"))):
            continue  # a live writer (maybe this process) owns it
        if m.group("kind") == "old":
            backups.append(p)
        else:
            shutil.rmtree(p, ignore_errors=True)
    backups.sort(key=lambda p: p.stat().st_mtime)
    if backups and not target.exists():
        os.replace(backups.pop(), target)
        logger.warning("restored %s from an interrupted swap", target)
    for p in backups:
        shutil.rmtree(p, ignore_errors=True)


class AtomicDir:
    """A folder written under a temporary name and swapped in by :meth:`commit`.

    ``tmp`` is created next to ``target`` (same file system, so ``os.replace`` is a
    rename). :meth:`commit` renames an existing ``target`` to a backup, renames
    ``tmp`` to ``target`` and deletes the backup; a process killed between the two
    renames leaves the backup, which the next writer of ``target`` restores first.

    Args:
        target: the final folder.
    """

    def __init__(self, target: str | os.PathLike) -> None:
        self.target = Path(target)
        self.target.parent.mkdir(parents=True, exist_ok=True)
        _housekeep(self.target)
        self.tmp = Path(
            tempfile.mkdtemp(
                prefix=f".{self.target.name}.tmp-{os.getpid()}-", dir=self.target.parent
            )
        )
        umask = os.umask(0)
        os.umask(umask)
        self.tmp.chmod(0o777 & ~umask)  # mkdtemp makes 0700; outputs are plain folders
        self._done = False

    def commit(self) -> Path:
        """Swap the temporary folder in; returns ``target``."""
        if self._done:
            raise RuntimeError(f"{self.target}: already committed or aborted")
        backup = None
        if self.target.exists() or self.target.is_symlink():
            backup = (
                self.target.parent
                / f".{self.target.name}.old-{os.getpid()}-{os.urandom(4).hex()}"
            )
            os.replace(self.target, backup)
        os.replace(self.tmp, self.target)
        self._done = True
        if backup is not None:
            if backup.is_dir() and not backup.is_symlink():
                shutil.rmtree(backup, ignore_errors=True)
            else:
                backup.unlink()
        return self.target

    def abort(self) -> None:
        """Delete the temporary folder; ``target`` is untouched."""
        if not self._done:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self._done = True


@contextmanager
def atomic_dir(target: str | os.PathLike) -> Iterator[Path]:
    """Context manager: yields a temporary folder that replaces ``target`` on success.

    On any exception (including ``KeyboardInterrupt``) the temporary folder is
    removed and ``target`` keeps its previous content.
    """
    d = AtomicDir(target)
    try:
        yield d.tmp
    except BaseException:
        d.abort()
        raise
    d.commit()


@contextmanager
def atomic_file(path: str | os.PathLike) -> Iterator[Path]:
    """Context manager: yields a temporary path that replaces ``path`` on success.

    The temporary file sits in the same folder (so the final ``os.replace`` is a
    rename) and keeps ``path``'s suffix (for writers that pick a format by it). On
    any exception it is removed and ``path`` keeps its previous content.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.tmp-{os.getpid()}-", suffix=path.suffix
    )
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_file(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` atomically as indented, key-sorted JSON with a final newline.

    numpy scalars and arrays, tensors and paths are converted to plain JSON values.
    """
    atomic_write_text(path, json.dumps(_jsonable(obj), indent=2, sort_keys=True) + "\n")


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):
        return _jsonable(x.tolist())  # numpy scalars and arrays, tensors
    return x


_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # a fixed member timestamp: the same bytes every run


def write_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """``np.savez_compressed`` with a fixed member timestamp (same bytes every run).

    Args:
        path: the ``.npz`` file (written in place: call it inside :func:`atomic_dir`).
        arrays: ``{name: array}``, any shapes; stored sorted by name, no pickles.
    """
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            buf = io.BytesIO()
            np.lib.format.write_array(
                buf, np.asanyarray(arrays[name]), allow_pickle=False
            )
            zf.writestr(info, buf.getvalue())
