"""File permissions of what sphnn writes: those of an ordinary ``open(path, "w")``.

Atomic writes go through `tempfile.mkstemp` / `tempfile.mkdtemp`,
which create ``0600`` files and ``0700`` folders whatever the umask; a result
renamed into place would keep them (others in the user's group could not read
a shared run). [`honour_umask`][sphnn.filemodes.honour_umask] gives the temporary the mode the umask
allows (``0666 & ~umask`` for files, ``0777 & ~umask`` for folders) before
the rename.
"""

from __future__ import annotations

import os
import threading

_lock = threading.Lock()


def current_umask() -> int:
    """The process umask (read without changing it for longer than a call)."""
    with _lock:
        mask = os.umask(0)
        os.umask(mask)
    return mask


def honour_umask(path: str | os.PathLike, *, directory: bool = False) -> None:
    """``chmod`` ``path`` to ``0666 & ~umask`` (``0777 & ~umask`` for a folder)."""
    base = 0o777 if directory else 0o666
    os.chmod(path, base & ~current_umask())


__all__ = ["current_umask", "honour_umask"]
