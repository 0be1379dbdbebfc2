"""Writing files so that a failure never leaves half a file behind, and never over an input.

Every file pokeplan writes goes through :func:`atomic_write`: a temporary file
beside the target, renamed over it only once complete. It refuses a target
that is one of the call's inputs (the same resolved path or the same inode)
and a target that is an existing SQLite file (a dataset is only ever written
by :class:`pokeplan.dataset.Dataset`), so no command can replace its own data.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable
from pathlib import Path

from .errors import InvalidArgumentType, OutputIsInput, PokeplanError

__all__ = ["atomic_write", "same_file", "check_output", "safe_slug", "is_sqlite_file"]

_SQLITE_MAGIC = b"SQLite format 3\x00"
_SQLITE_SIDECARS = ("-wal", "-shm", "-journal")
_SLUG_RE = re.compile(r"[^A-Za-z0-9_.+-]+")


def safetensors_parts(data: bytes) -> tuple[dict, dict]:
    """(tensors, the header's ``__metadata__``: {} when it has none) of a safetensors file's bytes;
    ValueError, with the reason, for bytes that are not one (truncated, foreign)."""
    import json

    from safetensors import SafetensorError
    from safetensors.numpy import load

    try:
        tensors = load(data)
        header = json.loads(data[8:8 + int.from_bytes(data[:8], "little")])
    except (SafetensorError, ValueError, UnicodeDecodeError, OSError, RecursionError, OverflowError) as exc:
        raise ValueError(str(exc)) from None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    return tensors, meta if isinstance(meta, dict) else {}


def same_file(a, b) -> bool:
    """True when paths ``a`` and ``b`` name the same file (resolved path, or inode for links)."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.resolve() == pb.resolve():
            return True
        return pa.exists() and pb.exists() and os.path.samefile(pa, pb)
    except OSError:
        return False


def is_sqlite_file(path) -> bool:
    """True when ``path`` is an existing file that starts with SQLite's header."""
    try:
        if not os.path.isfile(path):  # a pipe or a device would block or never end
            return False
        with open(path, "rb") as fh:
            return fh.read(16) == _SQLITE_MAGIC
    except OSError:
        return False


def check_output(path, inputs: Iterable = (), name: str = "out", allow_sqlite: bool = False) -> Path:
    """Raise :class:`OutputIsInput` if writing ``path`` would replace one of ``inputs`` or,
    unless ``allow_sqlite``, an existing SQLite dataset or one of its journal files (``-wal``,
    ``-shm``, ``-journal``: a killed writer's last samples live there). ``name`` is the
    argument's name. Inputs that are not paths (None, an object) are ignored."""
    if not isinstance(path, (str, os.PathLike)) or not str(path):
        raise InvalidArgumentType(f"{name} must be a file path, got {type(path).__name__}")
    path = Path(path)
    for src in inputs:
        if isinstance(src, (str, os.PathLike)) and str(src) and same_file(path, src):
            raise OutputIsInput(f"{name} {path} is the same file as the input {src}; "
                                "refusing to overwrite it")
    if not allow_sqlite:
        if is_sqlite_file(path):
            raise OutputIsInput(f"{name} {path} is an existing SQLite file (a dataset?); refusing to overwrite it")
        for suffix in _SQLITE_SIDECARS:
            if path.name.endswith(suffix) and is_sqlite_file(path.with_name(path.name[:-len(suffix)])):
                raise OutputIsInput(f"{name} {path} is the {suffix} file of the dataset "
                                    f"{path.name[:-len(suffix)]}; refusing to overwrite it")
    return path


def safe_slug(name: str, default: str = "object") -> str:
    """``name`` as a safe file-name stem: letters, digits and ``_.+-`` only, no leading dot,
    at most 64 characters (``"../../x"`` becomes ``"x"``); ``default`` when nothing is left."""
    slug = _SLUG_RE.sub("_", str(name)).strip("._-")[:64]
    return slug or default


def atomic_write(path, write: Callable, text: bool = False, error: type[PokeplanError] = PokeplanError,
                 what: str = "", inputs: Iterable = (), name: str = "out") -> Path:
    """Call ``write(fh)`` on a temporary file beside ``path``, then rename it over ``path``.

    Raises :class:`OutputIsInput` if ``path`` is one of ``inputs`` or an existing
    SQLite file, and ``error`` with a one-line message if ``path`` is a directory
    or cannot be written; the temporary file is removed and an existing ``path``
    is kept.
    """
    path = Path(path)
    label = f"{what} {path}".strip()
    if path.is_dir():
        raise error(f"{path} is a directory; give a file name")
    check_output(path, inputs, name)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    made = []  # folders this call creates, removed again if it fails
    try:
        parent = path.parent
        while not parent.exists() and parent != parent.parent:
            made.append(parent)
            parent = parent.parent
        for d in reversed(made):
            d.mkdir()
        with open(tmp, "w" if text else "wb", newline="" if text else None) as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException as exc:
        for undo in [lambda: tmp.unlink(missing_ok=True), *[(lambda d=d: d.rmdir()) for d in made]]:
            try:
                undo()
            except OSError:
                pass
        if isinstance(exc, OSError):
            raise error(f"cannot write {label}: {exc.strerror or exc}") from None
        raise
    return path
