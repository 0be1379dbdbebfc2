"""Writing files so that a failure never leaves half a file behind."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from .errors import PokeplanError

__all__ = ["atomic_write"]


def atomic_write(path, write: Callable, text: bool = False, error: type[PokeplanError] = PokeplanError,
                 what: str = "") -> Path:
    """Call ``write(fh)`` on a temporary file beside ``path``, then rename it over ``path``.

    Raises ``error`` with a one-line message if ``path`` is a directory or cannot
    be written; the temporary file is removed and an existing ``path`` is kept.
    """
    path = Path(path)
    label = f"{what} {path}".strip()
    if path.is_dir():
        raise error(f"{path} is a directory; give a file name")
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        if not path.parent.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w" if text else "wb", newline="" if text else None) as fh:
            write(fh)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise error(f"cannot write {label}: {exc.strerror}") from None
    return path
