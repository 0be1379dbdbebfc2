"""Scenes: the table's workspace and the obstacles on it (world frame, meters, radians).

A scene file is TOML::

    [workspace]            # the table, meters
    x = [-0.5, 0.5]
    y = [-0.4, 0.4]

    [[obstacles]]
    type = "box"           # box | cylinder | polygon | mesh
    center = [0.2, 0.0]
    size = [0.05, 0.30]    # box: x and y extents
    yaw = 0.0              # optional, radians
    name = "wall"          # optional; errors and plots use it

    [[obstacles]]
    type = "cylinder"
    center = [-0.2, 0.1]
    radius = 0.03

    [[obstacles]]
    type = "polygon"       # convex, world-frame points
    points = [[0.1, -0.3], [0.2, -0.3], [0.15, -0.2]]

    [[obstacles]]
    type = "mesh"          # footprint: convex hull of the vertices projected on the table
    file = "part.stl"      # relative to the scene file
    center = [0.0, 0.3]    # optional placement of the mesh origin
    yaw = 0.0
    scale = 1.0

Every obstacle may give ``height`` (default 0.1 m). All obstacles stand on the
table, so they are convex prisms; a box or cylinder is exact, a polygon or
mesh is the prism of its convex footprint.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import se2
from .errors import InvalidArgumentType, PokeplanError
from .objects import Contour
from .objects import _is_finite_number as _is_number
from .validate import parse_toml, read_text

__all__ = ["Obstacle", "Scene", "load_scene", "scene_from_toml", "builtin_scene_names", "SceneError",
           "DEFAULT_WORKSPACE"]

DEFAULT_WORKSPACE = (-0.5, 0.5, -0.4, 0.4)  # x_min, x_max, y_min, y_max (m)
MAX_WORKSPACE = 20.0  # m: every workspace coordinate lies within +-MAX_WORKSPACE
MAX_OBSTACLES = 1000


class SceneError(PokeplanError):
    """A scene file or scene definition that cannot be used."""


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle standing on the table.

    Attributes:
        kind: "box", "cylinder", "polygon" or "mesh".
        name: label used in messages.
        footprint: (M, 2) world-frame convex outline (a cylinder's is a 32-gon).
        height: m.
        center, size, yaw, radius: the primitive's parameters (box / cylinder).
    """

    kind: str
    name: str
    footprint: np.ndarray = field(repr=False)
    height: float = 0.1
    center: tuple[float, float] = (0.0, 0.0)
    size: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    radius: float = 0.0

    @classmethod
    def box(cls, center, size, yaw: float = 0.0, height: float = 0.1, name: str = "box") -> "Obstacle":
        center, (sx, sy) = _point(center, "center", name), _point(size, "size", name)
        yaw, height = _real(yaw, "yaw", name), _real(height, "height", name)
        if sx <= 0 or sy <= 0 or height <= 0:
            raise SceneError(f"obstacle {name!r}: box size and height must be positive")
        corners = np.array([[-sx / 2, -sy / 2], [sx / 2, -sy / 2], [sx / 2, sy / 2], [-sx / 2, sy / 2]])
        fp = se2.transform_points(np.array([center[0], center[1], yaw]), corners)
        return cls("box", name, fp, height, (float(center[0]), float(center[1])), (sx, sy), float(yaw))

    @classmethod
    def cylinder(cls, center, radius: float, height: float = 0.1, name: str = "cylinder") -> "Obstacle":
        center = _point(center, "center", name)
        radius, height = _real(radius, "radius", name), _real(height, "height", name)
        if radius <= 0 or height <= 0:
            raise SceneError(f"obstacle {name!r}: cylinder radius and height must be positive")
        a = np.linspace(0, 2 * np.pi, 32, endpoint=False)
        fp = np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])
        return cls("cylinder", name, fp, height, (float(center[0]), float(center[1])), radius=float(radius))

    @classmethod
    def polygon(cls, points, height: float = 0.1, name: str = "polygon", kind: str = "polygon") -> "Obstacle":
        height = _real(height, "height", name)
        if height <= 0:
            raise SceneError(f"obstacle {name!r}: height must be positive")
        try:
            contour = Contour(points)
        except PokeplanError as exc:
            raise SceneError(f"obstacle {name!r}: {exc}") from None
        c = contour.vertices.mean(axis=0)
        return cls(kind, name, contour.vertices, height, (float(c[0]), float(c[1])))


def _inflate(o: Obstacle, margin: float) -> Obstacle:
    """The obstacle grown by ``margin`` meters in every direction of the table plane."""
    if o.kind == "box":
        return Obstacle.box(o.center, (o.size[0] + 2 * margin, o.size[1] + 2 * margin), o.yaw, o.height, o.name)
    if o.kind == "cylinder":
        return Obstacle.cylinder(o.center, o.radius + margin, o.height, o.name)
    from shapely.geometry import Polygon

    grown = Polygon(o.footprint).buffer(margin, quad_segs=2)
    return Obstacle.polygon(np.asarray(grown.exterior.coords)[:-1], o.height, o.name, kind=o.kind)


@dataclass(frozen=True)
class Scene:
    """A workspace rectangle (x_min, x_max, y_min, y_max) in meters and its obstacles."""

    workspace: tuple[float, float, float, float] = DEFAULT_WORKSPACE
    obstacles: tuple[Obstacle, ...] = ()
    source: str = ""

    def __post_init__(self):
        ws = self.workspace
        if not (isinstance(ws, (tuple, list)) and len(ws) == 4 and all(_is_number(v) for v in ws)):
            raise SceneError(f"workspace must be four finite numbers (x_min, x_max, y_min, y_max), got {ws!r:.60}")
        x0, x1, y0, y1 = (float(v) for v in ws)
        if not (x0 < x1 and y0 < y1):
            raise SceneError(f"workspace needs x_min < x_max and y_min < y_max, got {self.workspace}")
        if max(abs(x0), abs(x1), abs(y0), abs(y1)) > MAX_WORKSPACE:
            raise SceneError(f"workspace {list(ws)} reaches past +-{MAX_WORKSPACE:g} m (sizes are in meters)")
        object.__setattr__(self, "workspace", (x0, x1, y0, y1))
        if isinstance(self.obstacles, (str, bytes)) or not hasattr(self.obstacles, "__iter__"):
            raise SceneError("obstacles must be a sequence of Obstacle")
        obstacles = tuple(self.obstacles)
        if not all(isinstance(o, Obstacle) for o in obstacles):
            raise SceneError("obstacles must be Obstacle objects (Obstacle.box, .cylinder, .polygon)")
        if len(obstacles) > MAX_OBSTACLES:
            raise SceneError(f"a scene holds at most {MAX_OBSTACLES} obstacles, got {len(obstacles)}")
        for o in obstacles:
            if not np.all(np.abs(o.footprint) <= 2 * MAX_WORKSPACE):
                raise SceneError(f"obstacle {o.name!r} reaches past +-{2 * MAX_WORKSPACE:g} m (sizes are in meters)")
        object.__setattr__(self, "obstacles", obstacles)

    def contains(self, points, margin: float = 0.0):
        """True where points (N, 2) lie inside the workspace shrunk by margin (m)."""
        p = np.asarray(points, dtype=float)
        x0, x1, y0, y1 = self.workspace
        return ((p[..., 0] >= x0 + margin) & (p[..., 0] <= x1 - margin)
                & (p[..., 1] >= y0 + margin) & (p[..., 1] <= y1 - margin))

    def inflated(self, margin: float) -> "Scene":
        """The same scene with every obstacle grown by ``margin`` (m); the workspace is unchanged."""
        if margin <= 0:
            return self
        return Scene(self.workspace, tuple(_inflate(o, margin) for o in self.obstacles), self.source)

    def to_dict(self) -> dict:
        return {"workspace": list(self.workspace),
                "obstacles": [{"kind": o.kind, "name": o.name, "footprint": o.footprint.round(6).tolist(),
                               "height": o.height} for o in self.obstacles]}


# --- loading -----------------------------------------------------------------------------
_FIELDS = {
    "box": ({"type", "center", "size"}, {"yaw", "height", "name"}),
    "cylinder": ({"type", "center", "radius"}, {"height", "name"}),
    "polygon": ({"type", "points"}, {"height", "name"}),
    "mesh": ({"type", "file"}, {"center", "yaw", "scale", "height", "name"}),
}


def _line_of(text: str, index: int | None, key: str) -> int | None:
    """1-based line of ``key`` in the ``index``-th [[obstacles]] table (or in [workspace])."""
    lines = text.splitlines()
    current, count = None, -1
    for i, ln in enumerate(lines):
        s = ln.strip()
        if s.startswith("[[obstacles]]"):
            count += 1
            current = ("obstacle", count)
        elif s.startswith("[workspace]"):
            current = ("workspace", None)
        elif s.startswith("["):
            current = ("other", None)
        elif re.match(rf"{re.escape(key)}\s*=", s):
            if (index is None and current == ("workspace", None)) or current == ("obstacle", index):
                return i + 1
    return None


def builtin_scene_names() -> list[str]:
    """Names of the scenes shipped with pokeplan (the benchmark's obstacle scenes)."""
    from importlib import resources

    files = resources.files("pokeplan").joinpath("builtin_scenes").iterdir()
    return sorted(p.name[:-5] for p in files if p.name.endswith(".toml"))


def load_scene(path=None) -> Scene:
    """A scene by built-in name (``"wall_gap"``), from a TOML file, or the empty
    default table when ``path`` is None."""
    if path is None:
        return Scene()
    if isinstance(path, Scene):
        return path
    if not isinstance(path, (str, Path)):
        raise InvalidArgumentType(f"scene must be a Scene, a built-in name or a .toml path, got {type(path).__name__}")
    name = str(path)
    try:
        exists, is_file = Path(name).exists(), Path(name).is_file()
    except OSError as exc:  # the OS refuses the name (too long, ...)
        raise SceneError(f"cannot read scene file {name}: {exc.strerror}") from None
    if not name.endswith(".toml") and not exists and name in builtin_scene_names():
        from importlib import resources

        text = resources.files("pokeplan").joinpath("builtin_scenes", name + ".toml").read_text()
        return scene_from_toml(text, f"builtin:{name}")
    path = Path(path)
    if not is_file:
        raise SceneError(f"scene file {path} does not exist (built-ins: {', '.join(builtin_scene_names())})")
    text = read_text(path, "scene file", SceneError)
    return scene_from_toml(text, str(path), base=path.parent)


def scene_from_toml(text: str, where: str = "<scene>", base: Path | None = None) -> Scene:
    """A Scene from TOML text; ``where`` names it in errors, ``base`` resolves mesh paths."""
    if not isinstance(text, str):
        raise InvalidArgumentType(f"text must be the TOML text (str), got {type(text).__name__}")
    data = parse_toml(text, where, SceneError)

    def fail(index, key, msg):
        line = _line_of(text, index, key)
        at = f"{where}:{line}" if line else where
        owner = "workspace" if index is None else f"obstacle {index + 1}"
        raise SceneError(f"{at}: {owner}: field '{key}' {msg}")

    unknown = set(data) - {"workspace", "obstacles"}
    if unknown:
        raise SceneError(f"{where}: unknown top-level field(s) {', '.join(sorted(unknown))}")
    ws = data.get("workspace", {})
    if not isinstance(ws, dict):
        raise SceneError(f"{where}: 'workspace' must be a table ([workspace] with x = [min, max], y = [min, max])")
    bounds = list(DEFAULT_WORKSPACE)
    for k, (i, j) in (("x", (0, 1)), ("y", (2, 3))):
        if k in ws:
            v = ws[k]
            if not (_is_numbers(v, 2) and v[0] < v[1]):
                fail(None, k, "must be [min, max] with min < max (m)")
            bounds[i], bounds[j] = float(v[0]), float(v[1])
    extra = set(ws) - {"x", "y"}
    if extra:
        fail(None, sorted(extra)[0], "is not a workspace field (x, y)")
    obstacles = []
    raw = data.get("obstacles", [])
    if not isinstance(raw, list):
        raise SceneError(f"{where}: 'obstacles' must be an array of tables ([[obstacles]])")
    if len(raw) > MAX_OBSTACLES:
        raise SceneError(f"{where}: a scene holds at most {MAX_OBSTACLES} obstacles, got {len(raw)}")
    for i, ob in enumerate(raw):
        if not isinstance(ob, dict):
            raise SceneError(f"{where}: obstacle {i + 1} must be a table ([[obstacles]]), got {type(ob).__name__}")
        kind = ob.get("type")
        if not isinstance(kind, str) or kind not in _FIELDS:
            fail(i, "type", f"must be one of box, cylinder, polygon, mesh (got {kind!r})")
        need, opt = _FIELDS[kind]
        for key in sorted(need - set(ob)):
            raise SceneError(f"{where}: obstacle {i + 1} ({kind}): missing field '{key}'")
        for key in sorted(set(ob) - need - opt):
            fail(i, key, f"is not a {kind} field")
        name = ob.get("name", f"{kind} {i + 1}")
        if not isinstance(name, str) or len(name) > 100:
            fail(i, "name", "must be a string of at most 100 characters")
        height = ob.get("height", 0.1)
        if not (_is_number(height) and 0 < height <= 10.0):
            fail(i, "height", "must be a positive number of at most 10 (m)")
        if "center" in ob and not _is_numbers(ob["center"], 2):
            fail(i, "center", "must be [x, y] (m)")
        if "yaw" in ob and not (_is_number(ob["yaw"]) and abs(ob["yaw"]) <= 1000.0):
            fail(i, "yaw", "must be a number of at most 1000 in size (rad)")
        try:
            if kind == "box":
                if not (_is_numbers(ob["size"], 2) and min(ob["size"]) > 0):
                    fail(i, "size", "must be [x extent, y extent] with positive values (m)")
                obstacles.append(Obstacle.box(ob["center"], ob["size"], float(ob.get("yaw", 0.0)), height, name))
            elif kind == "cylinder":
                if not (_is_number(ob["radius"]) and ob["radius"] > 0):
                    fail(i, "radius", "must be a positive number (m)")
                obstacles.append(Obstacle.cylinder(ob["center"], float(ob["radius"]), height, name))
            elif kind == "polygon":
                pts = ob["points"]
                if not (isinstance(pts, list) and len(pts) >= 3 and all(_is_numbers(p, 2) for p in pts)):
                    fail(i, "points", "must be a list of at least 3 [x, y] pairs (m)")
                try:
                    obstacles.append(Obstacle.polygon(pts, height, name))
                except SceneError as exc:
                    fail(i, "points", f"is not a convex polygon ({str(exc).split(': ', 1)[-1]})")
            else:
                obstacles.append(_mesh_obstacle(ob, i, name, height, base, fail))
        except SceneError:
            raise
    try:
        return Scene(tuple(bounds), tuple(obstacles), source=where)
    except SceneError as exc:
        raise SceneError(f"{where}: {exc}") from None


def _mesh_obstacle(ob, i, name, height, base, fail) -> Obstacle:
    from scipy.spatial import ConvexHull, QhullError

    from .meshes import read_mesh_vertices

    f = Path(str(ob["file"]))
    path = f if base is None or f.is_absolute() else base / f
    if not path.is_file():
        fail(i, "file", f"names {path}, which does not exist")
    scale = ob.get("scale", 1.0)
    if not (_is_number(scale) and scale > 0):
        fail(i, "scale", "must be a positive number")
    verts = read_mesh_vertices(path, scale, f"obstacle {i + 1}", SceneError)
    try:
        hull = ConvexHull(verts[:, :2])
    except (QhullError, ValueError) as exc:
        fail(i, "file", f"is a flat or degenerate mesh ({str(exc)[:60]})")
    center = ob.get("center", [0.0, 0.0])
    pts = se2.transform_points(np.array([center[0], center[1], float(ob.get("yaw", 0.0))]), verts[hull.vertices, :2])
    h = float(ob.get("height", max(float(np.ptp(verts[:, 2])), 1e-3)))
    return Obstacle.polygon(pts, h, name, kind="mesh")


def _real(v, what: str, name) -> float:
    """A finite real number for an obstacle's field, else SceneError naming it."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
        raise SceneError(f"obstacle {name!r}: {what} must be a finite number, got {v!r:.30}")
    return float(v)


def _point(v, what: str, name) -> tuple[float, float]:
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != 2:
        raise SceneError(f"obstacle {name!r}: {what} must be two numbers (m), got {v!r:.30}")
    return _real(v[0], what, name), _real(v[1], what, name)




def _is_numbers(v, n) -> bool:
    return isinstance(v, list) and len(v) == n and all(_is_number(x) for x in v)
