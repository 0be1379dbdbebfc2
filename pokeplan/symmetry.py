"""Symmetries of an object and the push samples they give for free.

Quasi-static pushing on a table with isotropic friction is equivariant under
the plane's isometries: if an isometry ``g`` (a rotation about the object's
centre, or a reflection about a line through it) maps the footprint onto
itself and leaves the mass distribution unchanged, then the push ``g(p)``
moves the object by ``g(Δ)`` whenever the push ``p`` moved it by ``Δ``. One
explored push is then worth ``|G|`` pushes, where ``G`` is the object's
symmetry group (4 for a box or an ellipse, 6 for an equilateral triangle).

Object frame, meters and radians. A push is its features
⟨x_p, y_p, α_p, β_p, d_p⟩ (contact point, inward normal angle, push angle to
the normal, distance) and its outcome the displacement (dx, dy, dθ) in the
object frame at the push's start. Under a rotation by ψ:
``p → R(ψ)p``, ``α → α + ψ``, ``β → β``, ``(dx, dy) → R(ψ)(dx, dy)``,
``dθ → dθ``. Under the reflection about the axis at angle φ (matrix
``M = [[cos 2φ, sin 2φ], [sin 2φ, −cos 2φ]]``): ``p → Mp``, ``α → 2φ − α``,
``β → −β``, ``(dx, dy) → M(dx, dy)``, ``dθ → −dθ`` (a mirror turns
clockwise into anticlockwise). ``d`` never changes.

What is checked is the footprint (its vertices map onto its vertices) and the
centre of mass (it is fixed); that the whole pressure distribution shares the
symmetry is the assumption a user makes by asking for it
(``pokeplan fit --symmetric``). PyBullet's friction depends a little on the
object's yaw in the world (see :mod:`pokeplan.worlds.pybullet`), which no
object-frame symmetry can express; it stays part of the model's error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import se2
from .errors import InvalidArgument

__all__ = ["Symmetry", "object_symmetries", "augment"]


@dataclass(frozen=True)
class Symmetry:
    """One isometry of the object frame: ``kind`` "rotation" by ``angle`` about the origin, or
    "reflection" about the line through the origin at ``angle`` (radians)."""

    kind: str
    angle: float

    def map_points(self, points) -> np.ndarray:
        """Points or vectors (N, 2), object frame."""
        p = np.asarray(points, float)
        return p @ self._matrix().T

    def _matrix(self) -> np.ndarray:
        if self.kind == "rotation":
            c, s = math.cos(self.angle), math.sin(self.angle)
            return np.array([[c, -s], [s, c]])
        c, s = math.cos(2 * self.angle), math.sin(2 * self.angle)
        return np.array([[c, s], [s, -c]])

    def apply(self, features, displacements) -> tuple[np.ndarray, np.ndarray]:
        """The images (N, 5), (N, 3) of pushes and their displacements (see the module docstring)."""
        f = np.array(features, float, ndmin=2)
        y = np.array(displacements, float, ndmin=2)
        f[:, :2] = self.map_points(f[:, :2])
        y[:, :2] = self.map_points(y[:, :2])
        if self.kind == "rotation":
            f[:, 2] = se2.wrap_angle(f[:, 2] + self.angle)
        else:
            f[:, 2] = se2.wrap_angle(2 * self.angle - f[:, 2])
            f[:, 3] = -f[:, 3]
            y[:, 2] = -y[:, 2]
        return f, y

    def describe(self) -> str:
        what = "rotation by" if self.kind == "rotation" else "reflection about the axis at"
        return f"{what} {math.degrees(self.angle):.1f}°"


def object_symmetries(spec, tolerance: float = 1e-4) -> list[Symmetry]:
    """The isometries other than the identity that map ``spec``'s footprint onto itself and
    fix its centre of mass (``spec.com_offset``), within ``tolerance`` meters.

    Candidates: reflections about the axes through the vertices and the edge midpoints (a
    polygon's mirror axes pass through one of them) and rotations taking the first vertex
    to another vertex at the same distance from the centre.
    """
    v = np.asarray(spec.contour.vertices, float)
    com = np.asarray(spec.com_offset, float)
    candidates = []
    for p in np.vstack([v, 0.5 * (v + np.roll(v, -1, axis=0))]):
        if np.hypot(*p) > tolerance:
            candidates.append(Symmetry("reflection", float(np.mod(math.atan2(p[1], p[0]), math.pi))))
    r = np.hypot(v[:, 0], v[:, 1])
    a0 = math.atan2(v[0, 1], v[0, 0])
    for j in range(1, len(v)):
        if abs(r[j] - r[0]) <= tolerance:
            candidates.append(Symmetry("rotation", float(np.mod(math.atan2(v[j, 1], v[j, 0]) - a0, 2 * math.pi))))
    out: list[Symmetry] = []
    for g in candidates:
        if any(g.kind == h.kind and _same_angle(g, h) for h in out):
            continue
        if g.kind == "rotation" and min(g.angle, 2 * math.pi - g.angle) < 1e-6:
            continue
        mapped = g.map_points(v)
        gaps = np.min(np.linalg.norm(mapped[:, None] - v[None], axis=-1), axis=1)
        if np.max(gaps) <= tolerance and np.linalg.norm(g.map_points(com[None])[0] - com) <= tolerance:
            out.append(g)
    return sorted(out, key=lambda g: (g.kind, g.angle))


def _same_angle(g: Symmetry, h: Symmetry) -> bool:
    period = math.pi if g.kind == "reflection" else 2 * math.pi
    d = abs(g.angle - h.angle) % period
    return min(d, period - d) < 1e-6


def augment(features, displacements, symmetries) -> tuple[np.ndarray, np.ndarray]:
    """The images of every push under every symmetry, (N·K, 5) and (N·K, 3), without the
    originals: for each symmetry in turn, all N pushes."""
    syms = list(symmetries)
    if not all(isinstance(g, Symmetry) for g in syms):
        raise InvalidArgument("symmetries must be Symmetry objects (from object_symmetries)")
    f = np.array(features, float, ndmin=2)
    if not syms:
        return np.empty((0, f.shape[1])), np.empty((0, 3))
    parts = [g.apply(f, displacements) for g in syms]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
