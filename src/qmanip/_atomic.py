"""Atomic file writes: a reader sees the old file or the whole new one, never half of it."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, write: Callable[[str], None], replace: bool = True) -> Path:
    """Call ``write(tmp)`` on a temporary path in ``path``'s folder, then move it to ``path``.

    ``replace=True`` renames it over whatever is there; ``replace=False`` creates ``path``
    exclusively (a hard link, so a reader still never sees half a file) and raises
    :class:`FileExistsError` when ``path`` appeared in the meantime, leaving that file alone. On any
    error the temporary file is removed and ``path`` is left as it was. The file gets the
    permissions any new file gets (``0o666`` less the umask), not ``mkstemp``'s private ``0o600``.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        write(tmp)
        if replace:
            os.replace(tmp, path)
        else:
            _create(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not exc.filename:
            exc.filename = str(path)  # a full disk reports no name of its own
        raise
    return path


def _create(tmp: str, path: Path) -> None:
    """Move ``tmp`` to a ``path`` that must not exist (:class:`FileExistsError` if it does)."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise FileExistsError(17, "exists (created while this command ran); pass --force to replace it",
                              str(path)) from None
    except OSError:  # a file system without hard links: claim the name first, then fill it
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        os.close(fd)
        os.replace(tmp, path)
        return
    os.unlink(tmp)
