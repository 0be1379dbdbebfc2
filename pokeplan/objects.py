"""Pushable objects: specs, their convex contour, and the push representation.

Frames: the *object frame* has its origin at the footprint's area centroid
(the geometric centre) with the table plane as its x-y plane; all contour
points, contact points, normals and push directions here are in the object
frame unless a name says ``_world``. Meters and radians throughout.

The push representation (Kayser et al., section II): a contact point
``(x_p, y_p)`` on the contour, the contour's *inward* normal angle ``alpha_p``
there, the angle ``beta_p`` between the push direction and that normal, and
the push distance ``d_p`` the pusher travels after touching. A push is
sampled and planned as the *control* ``(s, beta, d)`` where ``s`` in [0, 1)
is the arc-length parameter of the contact along the perimeter (uniform s is
uniform along the perimeter, starting at the first vertex, counter-clockwise).

Corners: at a vertex the normal is ill-defined; we use the normalised
bisector of the two adjacent edges' inward normals (the middle of the normal
cone). A uniform ``s`` lands on a vertex with probability zero, so this only
matters for hand-made pushes.

The stroke of a round pusher of radius ``r``: at contact its centre is
``c - r * n`` (tangent to the contour at ``c``); it travels ``d`` along the push
direction ``u`` (angle ``alpha + beta``); the pre-push point is ``clearance``
back along ``-u`` from the contact centre, clear of the object because the
contour is convex.
"""

from __future__ import annotations

import json
import math
import numbers
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from . import se2
from .errors import InvalidArgumentType, ObjectSpecError
from .files import safe_slug
from .validate import number, parse_toml, read_text

__all__ = [
    "Contour",
    "PushBounds",
    "Push",
    "Stroke",
    "ObjectSpec",
    "load_object",
    "builtin_object_names",
]

_VERTEX_TOL = 1e-9  # m of arc length within which a contact counts as a vertex

# plausible ranges for a pushable object on a table: a spec outside them is a unit mistake
MAX_OBJECT_RADIUS = 1.0  # m, centre to the farthest contour point
MIN_OBJECT_RADIUS = 0.003  # m
MAX_OBJECT_HEIGHT = 1.0  # m
MAX_OBJECT_MASS = 100.0  # kg
MAX_FRICTION = 5.0
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}")


def _exists(path: Path) -> bool:
    """Path.exists, False where the OS refuses the name (too long, ...)."""
    try:
        return path.exists()
    except OSError:
        return False


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except OSError:
        return False


def _is_finite_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


class Contour:
    """A convex polygon in the object frame, counter-clockwise, centroid at origin.

    Args:
        vertices: (M, 3 <= M) points in meters, any convex order; collinear
            and repeated points are dropped. Raises ObjectSpecError for a
            non-convex, self-intersecting or degenerate polygon.
    """

    def __init__(self, vertices):
        try:
            v = np.asarray(vertices, dtype=float)
        except (TypeError, ValueError):
            raise ObjectSpecError("vertices must be at least 3 finite (x, y) points of a contour") from None
        v = _convex_ccw(v)
        self.vertices = v  # (M, 2)
        edges = np.roll(v, -1, axis=0) - v
        self.edge_lengths = np.hypot(edges[:, 0], edges[:, 1])  # (M,)
        if np.any(self.edge_lengths < 1e-9):
            raise ObjectSpecError("contour is degenerate (an edge shorter than 1e-9 m)")
        self.edge_dirs = edges / self.edge_lengths[:, None]
        # inward normal of a CCW polygon: edge direction rotated +90 degrees
        self.edge_normals = np.stack([-self.edge_dirs[:, 1], self.edge_dirs[:, 0]], axis=1)
        self.perimeter = float(self.edge_lengths.sum())
        self.cumulative = np.concatenate([[0.0], np.cumsum(self.edge_lengths)])  # (M + 1,)
        bis = self.edge_normals + np.roll(self.edge_normals, 1, axis=0)
        self.vertex_normals = bis / np.linalg.norm(bis, axis=1, keepdims=True)

    @property
    def area(self) -> float:
        x, y = self.vertices[:, 0], self.vertices[:, 1]
        return float(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))

    @property
    def radius(self) -> float:
        """Largest distance of a vertex from the origin (m)."""
        return float(np.max(np.hypot(self.vertices[:, 0], self.vertices[:, 1])))

    def point_at(self, s):
        """Contact points and inward normals at arc-length parameters.

        Args:
            s: (N,) in [0, 1), wrapped modulo 1.
        Returns:
            points (N, 2) and inward normal angles alpha (N,) in radians.
        """
        s = np.mod(np.asarray(s, dtype=float), 1.0)
        arc = s * self.perimeter
        idx = np.clip(np.searchsorted(self.cumulative, arc, side="right") - 1, 0, len(self.vertices) - 1)
        t = arc - self.cumulative[idx]
        pts = self.vertices[idx] + t[..., None] * self.edge_dirs[idx]
        normals = self.edge_normals[idx].copy()
        at_start = t < _VERTEX_TOL
        at_end = (self.edge_lengths[idx] - t) < _VERTEX_TOL
        normals[at_start] = self.vertex_normals[idx[at_start]]
        nxt = (idx[at_end] + 1) % len(self.vertices)
        normals[at_end] = self.vertex_normals[nxt]
        alpha = np.arctan2(normals[..., 1], normals[..., 0])
        return pts, alpha

    def project(self, points):
        """Nearest contour points to ``points`` (N, 2): their parameter s (N,)."""
        return self._nearest(points)[0]

    def boundary_distance(self, points):
        """Distance (m) from points (N, 2) to the contour line (inside or outside)."""
        return self._nearest(points)[1]

    def _nearest(self, points):
        p = np.asarray(points, dtype=float)[:, None, :]  # (N, 1, 2)
        rel = p - self.vertices[None]  # (N, M, 2)
        t = np.clip(np.einsum("nmk,mk->nm", rel, self.edge_dirs), 0.0, self.edge_lengths[None])
        foot = self.vertices[None] + t[..., None] * self.edge_dirs[None]
        d2 = np.sum((p - foot) ** 2, axis=-1)
        best = np.argmin(d2, axis=1)
        rows = np.arange(len(best))
        arc = self.cumulative[best] + t[rows, best]
        return np.mod(arc / self.perimeter, 1.0), np.sqrt(d2[rows, best])

    def contains(self, points, margin: float = 0.0):
        """True where points (N, 2) lie inside the polygon shrunk by ``margin`` (m)."""
        p = np.asarray(points, dtype=float)
        rel = p[:, None, :] - self.vertices[None]
        inward = np.einsum("nmk,mk->nm", rel, self.edge_normals)
        return np.all(inward >= margin, axis=1)


def _convex_ccw(v: np.ndarray) -> np.ndarray:
    if v.dtype.kind not in "iuf":
        raise ObjectSpecError("vertices must be at least 3 finite (x, y) points of a contour")
    if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3 or not np.all(np.isfinite(v)):
        raise ObjectSpecError("vertices must be at least 3 finite (x, y) points of a contour")
    if np.max(np.abs(v)) > 1e3:
        raise ObjectSpecError(f"contour points lie up to {np.max(np.abs(v)):.3g} m from the origin; vertices are "
                              "in meters (a unit mistake?)")
    # drop repeated points (including a closing copy of the first)
    keep = np.hypot(*(np.roll(v, -1, axis=0) - v).T) > 1e-9
    v = v[keep]
    if len(v) < 3:
        raise ObjectSpecError("contour is degenerate (fewer than 3 distinct points)")
    e = (np.roll(v, -1, axis=0) - v) / np.max(np.abs(v))  # scaled first: huge coordinates must not overflow
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    scale = np.max(np.hypot(e[:, 0], e[:, 1])) ** 2
    turning = cross / scale
    if np.any(turning > 1e-9) and np.any(turning < -1e-9):
        raise ObjectSpecError("contour is not convex (pokeplan needs a convex bounding contour)")
    # drop collinear middle points (the vertex after edge i is i + 1)
    v = v[np.roll(np.abs(turning) > 1e-9, 1)]
    if len(v) < 3:
        raise ObjectSpecError("contour is degenerate (all points on a line)")
    x, y = v[:, 0], v[:, 1]
    area2 = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    if area2 < 0:
        v = v[::-1]
        area2 = -area2
    if area2 < 2e-8:
        raise ObjectSpecError(f"contour is degenerate (area {area2 / 2:.2e} m^2)")
    # a convex polygon turns once in total: reject star-shaped self-intersections
    e = np.roll(v, -1, axis=0) - v
    ang = np.arctan2(e[:, 1], e[:, 0])
    total = np.sum(se2.wrap_angle(np.roll(ang, -1) - ang))
    if abs(total - 2 * np.pi) > 1e-6:
        raise ObjectSpecError("contour is self-intersecting (not a simple convex polygon)")
    return v


@dataclass(frozen=True)
class PushBounds:
    """Bounds of the push controls: |beta| < beta_max (rad), d in [d_min, d_max] (m)."""

    beta_max: float = 0.5
    d_min: float = 0.01
    d_max: float = 0.08

    def __post_init__(self):
        number(self.beta_max, "beta_max", 0.0, math.pi / 2, low_open=True, high_open=True, unit="rad")
        number(self.d_min, "d_min", 0.001, 1.0, unit="m")  # a push shorter than 1 mm moves nothing
        number(self.d_max, "d_max", 0.0, 1.0, low_open=True, unit="m")
        if not (0.0 < self.d_min <= self.d_max):
            raise ObjectSpecError(
                f"push distances need 0 < d_min <= d_max, got d_min={self.d_min}, d_max={self.d_max}"
            )

    def sample(self, rng: np.random.Generator, n: int):
        """Uniform controls (n, 3): s in [0, 1), beta in (-beta_max, beta_max), d in [d_min, d_max]."""
        return np.stack(
            [
                rng.random(n),
                rng.uniform(-self.beta_max, self.beta_max, n),
                rng.uniform(self.d_min, self.d_max, n),
            ],
            axis=1,
        )

    @property
    def low(self):
        return np.array([0.0, -self.beta_max, self.d_min])

    @property
    def high(self):
        return np.array([1.0, self.beta_max, self.d_max])


@dataclass(frozen=True)
class Stroke:
    """World-frame pusher motion of N pushes, all (N, 2) in meters (N,) unit vectors.

    ``start`` is the pusher centre at contact, ``end`` after travelling ``d``,
    ``prepush`` the approach point ``clearance`` before the contact centre.
    """

    contact: np.ndarray
    direction: np.ndarray
    start: np.ndarray
    end: np.ndarray
    prepush: np.ndarray


@dataclass(frozen=True)
class Push:
    """One push, in the object frame and in the world (meters, radians).

    ``control`` is (s, beta, d); ``contact_object`` the contact in the object
    frame; the ``*_world`` fields are at the object pose the push was made for:
    contact point, unit direction, pusher centre at contact (``start_world``),
    after the stroke (``end_world``) and at the pre-push point.
    """

    control: np.ndarray
    contact_object: np.ndarray
    contact_world: np.ndarray
    direction_world: np.ndarray
    start_world: np.ndarray
    end_world: np.ndarray
    prepush_world: np.ndarray

    @property
    def beta(self) -> float:
        return float(self.control[1])

    @property
    def distance(self) -> float:
        return float(self.control[2])

    def to_dict(self) -> dict:
        return {"contact_object": self.contact_object.tolist(), "contact_world": self.contact_world.tolist(),
                "direction_world": self.direction_world.tolist(), "beta": self.beta, "distance": self.distance,
                "s": float(self.control[0]), "prepush_world": self.prepush_world.tolist(),
                "end_world": self.end_world.tolist()}


@dataclass(frozen=True)
class ObjectSpec:
    """A pushable object: shape, mass properties and table friction.

    Attributes:
        name: identifier stored with datasets and models.
        shape: "box", "polygon" or "mesh".
        contour: footprint in the object frame.
        height: prism height (m); for a mesh the mesh's height.
        mass: kg. friction: object-table Coulomb coefficient.
        com_offset: centre of mass (x, y) in the object frame (m).
        mesh_vertices: (K, 3) convex-hull vertices in the object frame (mesh only).
    """

    name: str
    shape: str
    contour: Contour = field(repr=False, compare=False)
    height: float
    mass: float
    friction: float
    com_offset: tuple[float, float] = (0.0, 0.0)
    mesh_vertices: np.ndarray | None = field(default=None, repr=False, compare=False)
    source: str = ""

    def __post_init__(self):
        # names of specs read back from datasets and models predate the TOML rule (NAME_RE): any
        # printable name is kept; a name becomes a file name only through pokeplan.files.safe_slug
        if not isinstance(self.name, str) or not 0 < len(self.name) <= 200 or not self.name.isprintable():
            raise ObjectSpecError(f"object name must be 1-200 printable characters, got {self.name!r:.70}")
        if self.shape not in ("box", "polygon", "mesh"):
            raise ObjectSpecError(f"object {self.name!r}: shape must be box, polygon or mesh, got {self.shape!r:.30}")
        if not isinstance(self.contour, Contour):
            raise InvalidArgumentType(f"contour must be a Contour, got {type(self.contour).__name__}")
        for key, value in (("height", self.height), ("mass", self.mass), ("friction", self.friction)):
            if not _is_finite_number(value):
                raise ObjectSpecError(f"object {self.name!r}: {key} must be a finite number, got {value!r:.40}")
        if not (self.height > 0 and self.mass > 0 and self.friction >= 0):
            raise ObjectSpecError(
                f"object {self.name!r}: height and mass must be positive and friction non-negative"
            )
        com = self.com_offset
        if not (isinstance(com, (tuple, list)) and len(com) == 2 and all(_is_finite_number(c) for c in com)):
            raise ObjectSpecError(f"object {self.name!r}: com_offset must be two finite numbers (m), got {com!r:.40}")
        if not self.contour.contains(np.array([self.com_offset]))[0]:
            raise ObjectSpecError(
                f"object {self.name!r}: com_offset {list(self.com_offset)} lies outside the contour"
            )

    def check_plausible(self) -> "ObjectSpec":
        """Raise ObjectSpecError unless this is a pushable object on a table: 3 mm to 1 m from the
        centre to the farthest contour point, 1 mm to 1 m tall, 1 g to 100 kg, friction at most 5.
        New specs (object files) must pass; specs read back from datasets and models are not held to it."""
        if not (1e-3 <= self.height <= MAX_OBJECT_HEIGHT and 1e-3 <= self.mass <= MAX_OBJECT_MASS
                and self.friction <= MAX_FRICTION):
            raise ObjectSpecError(
                f"object {self.name!r}: needs 1 mm <= height <= {MAX_OBJECT_HEIGHT:g} m, 1 g <= mass <= "
                f"{MAX_OBJECT_MASS:g} kg and friction <= {MAX_FRICTION:g} (got {self.height:g} m, {self.mass:g} kg, "
                f"{self.friction:g})"
            )
        if not MIN_OBJECT_RADIUS <= self.contour.radius <= MAX_OBJECT_RADIUS:
            raise ObjectSpecError(
                f"object {self.name!r}: its footprint reaches {self.contour.radius:g} m from its centre; a "
                f"pushable object reaches {MIN_OBJECT_RADIUS * 1000:g} mm to {MAX_OBJECT_RADIUS:g} m from its centre "
                "to its farthest point (sizes are in meters)"
            )
        return self

    # --- push representation -------------------------------------------------
    def features(self, controls):
        """Controls (N, 3) (s, beta, d) -> features (N, 5) <x_p, y_p, alpha_p, beta_p, d_p>."""
        c = np.atleast_2d(np.asarray(controls, dtype=float))
        pts, alpha = self.contour.point_at(c[:, 0])
        return np.column_stack([pts, alpha, c[:, 1], c[:, 2]])

    def push_directions(self, controls):
        """Unit push directions (N, 2) in the object frame for controls (N, 3)."""
        c = np.atleast_2d(np.asarray(controls, dtype=float))
        _, alpha = self.contour.point_at(c[:, 0])
        ang = alpha + c[:, 1]
        return np.stack([np.cos(ang), np.sin(ang)], axis=1)

    def stroke(self, pose, controls, pusher_radius: float, clearance: float) -> Stroke:
        """World-frame pusher stroke for controls (N, 3) applied at object pose (3,)."""
        c = np.atleast_2d(np.asarray(controls, dtype=float))
        pts, alpha = self.contour.point_at(c[:, 0])
        n = np.stack([np.cos(alpha), np.sin(alpha)], axis=1)
        u = np.stack([np.cos(alpha + c[:, 1]), np.sin(alpha + c[:, 1])], axis=1)
        start = pts - pusher_radius * n
        end = start + c[:, 2:3] * u
        prepush = start - clearance * u
        pose = np.asarray(pose, dtype=float)
        contact, start_w, end_w, prepush_w = se2.transform_points(pose, np.stack([pts, start, end, prepush]))
        return Stroke(contact=contact, direction=se2.rotate(u, pose[2]), start=start_w, end=end_w, prepush=prepush_w)

    def push_at(self, pose, control, pusher_radius: float, clearance: float) -> Push:
        """The :class:`Push` of control (s, beta, d) for the object at world ``pose``."""
        c = np.asarray(control, dtype=float).reshape(3)
        st = self.stroke(pose, c[None], pusher_radius, clearance)
        return Push(c.copy(), self.features(c[None])[0, :2], st.contact[0], st.direction[0], st.start[0], st.end[0],
                    st.prepush[0])

    def controls_from_stroke(self, pose, start_world, end_world, pusher_radius: float):
        """Inverse of :meth:`stroke`: pusher centre at contact and end (N, 2) -> controls (N, 3).

        The contact is the contour point nearest the pusher centre.
        """
        pose = np.asarray(pose, dtype=float)
        inv = se2.inverse(pose)
        q0 = se2.transform_points(inv, np.atleast_2d(start_world))
        q1 = se2.transform_points(inv, np.atleast_2d(end_world))
        s = self.contour.project(q0)
        _, alpha = self.contour.point_at(s)
        v = q1 - q0
        d = np.hypot(v[:, 0], v[:, 1])
        beta = se2.wrap_angle(np.arctan2(v[:, 1], v[:, 0]) - alpha)
        return np.column_stack([s, beta, d])

    def same_footprint(self, other, atol: float = 1e-6) -> bool:
        """True when ``other`` (an ObjectSpec, or contour vertices (M, 2) in m) has this contour (the
        same vertices within ``atol`` m)."""
        a = self.contour.vertices
        b = other.contour.vertices if isinstance(other, ObjectSpec) else np.asarray(other, float)
        return a.shape == b.shape and bool(np.allclose(a, b, atol=atol))

    def footprint_world(self, pose):
        """Contour vertices (M, 2) at ``pose`` (3,), or (N, M, 2) for poses (N, 3)."""
        return se2.transform_points(pose, self.contour.vertices)

    def to_dict(self) -> dict:
        """A JSON-able description, stored with datasets and models."""
        d = {
            "name": self.name,
            "shape": self.shape,
            "contour": self.contour.vertices.round(9).tolist(),
            "height": self.height,
            "mass": self.mass,
            "friction": self.friction,
            "com_offset": list(self.com_offset),
        }
        if self.mesh_vertices is not None:
            d["mesh_vertices"] = self.mesh_vertices.round(9).tolist()
        return d

    def fingerprint(self) -> str:
        """Canonical JSON of :meth:`to_dict`, to compare objects across files."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "ObjectSpec":
        """The inverse of :meth:`to_dict`; a malformed description is an ObjectSpecError."""
        if not isinstance(d, dict):
            raise ObjectSpecError(f"an object description must be a mapping, got {type(d).__name__}")
        try:
            mv = d.get("mesh_vertices")
            com = d.get("com_offset", (0.0, 0.0))
            if not isinstance(d["shape"], str) or d["shape"] not in _SHAPE_KEYS:
                raise ValueError(f"shape {d['shape']!r:.30}")
            if not (isinstance(com, (list, tuple)) and len(com) == 2):
                raise ValueError("com_offset")
            return cls(
                name=d["name"],
                shape=d["shape"],
                contour=Contour(d["contour"]),
                height=float(d["height"]),
                mass=float(d["mass"]),
                friction=float(d["friction"]),
                com_offset=(float(com[0]), float(com[1])),
                mesh_vertices=None if mv is None else np.asarray(mv, dtype=float).reshape(-1, 3),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ObjectSpecError(f"a malformed object description ({type(exc).__name__}: {str(exc)[:60]})") from None


# --- loading specs ---------------------------------------------------------------

_COMMON_KEYS = {"name", "shape", "mass", "friction", "com_offset", "description"}
_SHAPE_KEYS = {"box": {"size"}, "polygon": {"points", "height"}, "mesh": {"file", "scale"}}


def as_contour(obj, vertices: bool = False) -> Contour:
    """The footprint of ``obj``: an :class:`ObjectSpec`'s contour, a :class:`Contour` as it is, or
    (with ``vertices``) a new Contour from (M, 2) points; InvalidArgumentType for anything else."""
    if isinstance(obj, ObjectSpec):
        return obj.contour
    if isinstance(obj, Contour):
        return obj
    if vertices:
        return Contour(obj)
    raise InvalidArgumentType(f"expected an ObjectSpec or a Contour, got {type(obj).__name__}")


def builtin_object_names() -> list[str]:
    """Names of the objects shipped with pokeplan."""
    files = resources.files("pokeplan").joinpath("builtin_objects").iterdir()
    return sorted(p.name[:-5] for p in files if p.name.endswith(".toml"))


PROTOCOL_NAME_RE = re.compile(r"pn_(polygon|ellipse)_\d\d")


def load_object(name_or_path) -> ObjectSpec:
    """An object spec by built-in name (``"box_uniform"``, or one of Push-Net's protocol prisms
    ``pn_polygon_01..12`` and ``pn_ellipse_01..12``, uniform) or TOML file path; an
    :class:`ObjectSpec` is returned as it is."""
    if isinstance(name_or_path, ObjectSpec):
        return name_or_path
    if not isinstance(name_or_path, (str, Path)):
        raise InvalidArgumentType(f"an object must be an ObjectSpec, a built-in name or a .toml path, got "
                                  f"{type(name_or_path).__name__}")
    text_name = str(name_or_path)
    path = Path(text_name)
    if path.suffix == ".toml" or _exists(path):
        if not _is_file(path):
            raise ObjectSpecError(f"object file {text_name} does not exist")
        return _spec_from_toml(read_text(path, "object file", ObjectSpecError), str(path), base=path.parent)
    if PROTOCOL_NAME_RE.fullmatch(text_name):
        from .protocol import protocol_object

        try:
            return protocol_object(text_name)
        except ValueError:
            pass
    if text_name not in builtin_object_names():
        raise ObjectSpecError(
            f"unknown object {text_name!r:.70}; built-ins: {', '.join(builtin_object_names())}, and the protocol "
            "prisms pn_polygon_01..12, pn_ellipse_01..12 (or give a .toml path)"
        )
    res = resources.files("pokeplan").joinpath("builtin_objects", text_name + ".toml")
    return _spec_from_toml(res.read_text(), f"builtin:{text_name}", base=None)


def _spec_from_toml(text: str, where: str, base: Path | None) -> ObjectSpec:
    data = parse_toml(text, where, ObjectSpecError)
    try:
        return _spec_from_data(data, where, base)
    except ObjectSpecError as exc:
        if str(exc).startswith(where):
            raise
        raise ObjectSpecError(f"{where}: {exc}") from None


def _spec_from_data(data: dict, where: str, base: Path | None) -> ObjectSpec:
    shape = data.get("shape")
    if not isinstance(shape, str) or shape not in _SHAPE_KEYS:
        raise ObjectSpecError(f"{where}: 'shape' must be one of box, polygon, mesh (got {shape!r})")
    unknown = set(data) - _COMMON_KEYS - _SHAPE_KEYS[shape]
    if unknown:
        raise ObjectSpecError(f"{where}: unknown field(s) {', '.join(sorted(unknown))} for a {shape}")
    name = data["name"] if "name" in data else safe_slug(Path(where).stem if base is not None
                                                         else where.split(":")[-1], default="")
    if name == "":
        raise ObjectSpecError(f"{where}: its file name makes no safe object name; give one (name = \"my_part\")")
    if not isinstance(data.get("description", ""), str):
        raise ObjectSpecError(f"{where}: 'description' must be a string")
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise ObjectSpecError(f"{where}: 'name' must be 1-64 letters, digits and _ . + - starting with a letter or "
                              f"digit (it names files), got {name!r:.60}")

    def number(key, default=None):
        val = data.get(key, default)
        if val is None:
            raise ObjectSpecError(f"{where}: missing field '{key}'")
        if not _is_finite_number(val):
            raise ObjectSpecError(f"{where}: field '{key}' must be a number, got {val!r}")
        return float(val)

    def vector(key, n, default=None):
        val = data.get(key, default)
        if val is None:
            raise ObjectSpecError(f"{where}: missing field '{key}'")
        if (
            not isinstance(val, list)
            or len(val) != n
            or not all(_is_finite_number(x) for x in val)
        ):
            raise ObjectSpecError(f"{where}: field '{key}' must be a list of {n} numbers")
        return [float(x) for x in val]

    mass = number("mass")
    friction = number("friction")
    com = vector("com_offset", 2, [0.0, 0.0])
    if mass <= 0:
        raise ObjectSpecError(f"{where}: 'mass' must be positive, got {mass}")
    if friction < 0:
        raise ObjectSpecError(f"{where}: 'friction' must be non-negative, got {friction}")
    mesh_vertices = None
    if shape == "box":
        sx, sy, sz = vector("size", 3)
        if min(sx, sy, sz) <= 0:
            raise ObjectSpecError(f"{where}: box 'size' must be positive, got {[sx, sy, sz]}")
        contour = Contour([[-sx / 2, -sy / 2], [sx / 2, -sy / 2], [sx / 2, sy / 2], [-sx / 2, sy / 2]])
        height = sz
    elif shape == "polygon":
        pts = data.get("points")
        if not (isinstance(pts, list) and 3 <= len(pts) <= 1000
                and all(isinstance(p, list) and len(p) == 2 and all(_is_finite_number(x) for x in p) for p in pts)):
            raise ObjectSpecError(f"{where}: 'points' must be a list of 3 to 1000 [x, y] pairs of finite numbers")
        arr = np.asarray(pts, dtype=float)
        height = number("height")
        if height <= 0:
            raise ObjectSpecError(f"{where}: 'height' must be positive, got {height}")
        contour = _centred(Contour(arr), where)
    else:
        contour, mesh_vertices, height = _mesh_footprint(data, where, base)
    return ObjectSpec(
        name=str(name),
        shape=shape,
        contour=contour,
        height=height,
        mass=mass,
        friction=friction,
        com_offset=(com[0], com[1]),
        mesh_vertices=mesh_vertices,
        source=where,
    ).check_plausible()


def _centroid(contour: Contour) -> np.ndarray:
    v = contour.vertices
    x, y = v[:, 0], v[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a = cr.sum() / 2
    return np.array([np.sum((x + xn) * cr), np.sum((y + yn) * cr)]) / (6 * a)


def _centred(contour: Contour, where: str) -> Contour:
    """The same contour moved so that its area centroid is the origin."""
    return Contour(contour.vertices - _centroid(contour))


def _mesh_footprint(data: dict, where: str, base: Path | None):
    from .meshes import read_mesh_vertices

    file = data.get("file")
    if not isinstance(file, str) or not file:
        raise ObjectSpecError(f"{where}: a mesh needs 'file' (an OBJ or STL path)")
    path = Path(file) if base is None or Path(file).is_absolute() else base / file
    scale = data.get("scale", 1.0)
    if not _is_finite_number(scale) or scale <= 0:
        raise ObjectSpecError(f"{where}: field 'scale' must be a positive number, got {scale!r:.40}")
    if not path.is_file():
        raise ObjectSpecError(f"{where}: mesh file {path} does not exist")
    verts = read_mesh_vertices(path, scale, where, ObjectSpecError)
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull2 = ConvexHull(verts[:, :2])
        hull3 = ConvexHull(verts)
    except QhullError:
        raise ObjectSpecError(f"{where}: mesh {path} is flat or degenerate") from None
    contour = Contour(verts[hull2.vertices, :2])
    offset = _centroid(contour)
    hv = verts[hull3.vertices] - np.array([offset[0], offset[1], verts[:, 2].min()])
    height = float(hv[:, 2].max())
    return Contour(contour.vertices - offset), hv, height


def spec_summary(spec: ObjectSpec) -> str:
    """One line describing an object, for the CLI."""
    return (
        f"{spec.name}: {spec.shape}, footprint {len(spec.contour.vertices)} vertices, "
        f"perimeter {spec.contour.perimeter:.3f} m, height {spec.height:.3f} m, mass {spec.mass:g} kg, "
        f"friction {spec.friction:g}, COM offset ({spec.com_offset[0]:+.3f}, {spec.com_offset[1]:+.3f}) m"
    )
