"""Reading mesh files (OBJ, STL, PLY, OFF) for object and obstacle footprints.

trimesh parses the file; this module first bounds its size and checks that a
text format is UTF-8 (trimesh would otherwise reach for an optional encoding
detector and fail with an unrelated message), and turns every failure into
one line of the caller's error class.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .errors import PokeplanError

__all__ = ["read_mesh_vertices", "MESH_FORMATS", "MAX_MESH_BYTES"]

MESH_FORMATS = ("obj", "stl", "ply", "off")
_TEXT_FORMATS = ("obj", "off")
MAX_MESH_BYTES = 64 << 20


def _binary_stl(raw: bytes) -> bool:
    """A binary STL: an 80-byte header, a triangle count n and exactly 50 bytes per triangle."""
    return len(raw) >= 84 and len(raw) == 84 + 50 * int.from_bytes(raw[80:84], "little")


def read_mesh_vertices(path, scale: float, where: str, error: type[PokeplanError]) -> np.ndarray:
    """The (K, 3) vertices of the mesh at ``path`` times ``scale`` (m), K >= 4, all finite.

    Raises ``error`` naming ``where`` for a missing, huge, foreign or empty file.
    """
    import trimesh  # heavy: imported only for meshes

    path = Path(path)
    fmt = path.suffix[1:].lower()
    if fmt not in MESH_FORMATS:
        raise error(f"{where}: mesh {path} has suffix {path.suffix or '(none)'!r}; pokeplan reads "
                    f"{', '.join('.' + f for f in MESH_FORMATS)}")
    try:
        size = path.stat().st_size
        if size > MAX_MESH_BYTES:
            raise error(f"{where}: mesh {path} is {size >> 20} MB; meshes are limited to {MAX_MESH_BYTES >> 20} MB")
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"{where}: cannot read mesh {path}: {exc.strerror}") from None
    if fmt in _TEXT_FORMATS or (fmt == "stl" and not _binary_stl(raw)) or (fmt == "ply" and b"ascii" in raw[:64]):
        try:
            raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise error(f"{where}: mesh {path} is neither a binary nor a UTF-8 text .{fmt} file "
                        f"(byte {exc.start} is not UTF-8)") from None
    try:
        mesh = trimesh.load(io.BytesIO(raw), file_type=fmt, force="mesh")
        verts = np.asarray(mesh.vertices, dtype=float) * float(scale)
    except Exception as exc:  # trimesh raises many kinds on bad files  # noqa: BLE001
        raise error(f"{where}: mesh {path} does not load ({type(exc).__name__}: {str(exc)[:80]})") from None
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) < 4 or not np.all(np.isfinite(verts)):
        raise error(f"{where}: mesh {path} has no usable vertices (needs at least 4 finite 3-D points)")
    return verts
