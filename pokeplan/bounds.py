"""Lower bounds on the number of pushes a plan needs (world frame, meters, radians).

A push moves the object from one pose to the next by the forward model's
prediction, so two facts about the model bound every plan from below:

* :class:`PushReach`: the largest distance ``T`` (m) the object's centre moves
  and the largest turn ``W`` (rad) in one push, over the push bounds.
* The centre's path: the planner checks the object swept between consecutive
  poses (interpolated linearly in x, y at ``check_step`` = 5 mm), so the
  *inscribed disc* of the footprint (centred on the pose's reference point, the
  footprint's centroid) is free at every checked pose. The polyline of centres
  therefore runs in the region where that disc fits (:func:`free_region`), and
  it is at least as long as the shortest path there (:func:`geodesic_length`).

A plan of K pushes that ends within ``position_tolerance`` (m) and
``orientation_tolerance`` (rad) of the goal thus needs
``K * T >= path - position_tolerance`` and ``K * W >= |wrap(goal θ - start θ)| -
orientation_tolerance``: :func:`push_lower_bound` returns the larger of the two
ceilings (or more: see below). :class:`DistanceField` is a grid version of the path length from
every point to one goal, for an optimiser's admissible cost-to-go.

Why the computed path is never too long:

* shapely's round buffer puts its vertices on the arc, so a buffered obstacle
  lies inside the true Minkowski sum (obstacle + disc): obstacles come out
  slightly small and paths slightly short. Mitre joins would do the opposite.
* The planner checks poses 5 mm apart, not the segments between them, and
  judges start and goal against the real obstacles but the plan against
  obstacles grown by ``margin``. If two points are both at least ``rho`` from a
  convex obstacle and ``L`` apart, every point of the segment between them is
  at least ``sqrt(rho² - L²/4)`` from it; :func:`push_lower_bound` buffers the
  obstacles by that smaller radius (a millimetre or two less), so the centres'
  polyline, and the last short hop to the goal, lie in the region it searches.
* Visibility is tested against the region grown by 0.1 µm, so rounding can only
  add sight lines, never remove them.

Where a start or goal centre lies outside that region (a start that touches an
obstacle), the bound falls back to the straight distance ``|goal - start|``,
which bounds every path. A sampled :class:`PushReach` can miss the model's true
maximum slightly; its ``margin`` (1 %) and a local refinement make that unlikely.

The two counts combine: K pushes whose translations add up to the path and whose
turns add up to the turn have a mean (translation, turn) inside the convex hull of
what one push achieves, and a push that moves far turns little, so
:meth:`PushReach.pushes` (the smallest K whose mean demand lies under the hull's
upper right edge) can exceed both ceilings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.polygon import orient

from . import se2, validate
from .errors import InvalidArgument, InvalidArgumentType
from .objects import ObjectSpec, PushBounds, as_contour
from .scene import Scene, load_scene

__all__ = ["PushReach", "inscribed_radius", "free_region", "geodesic_length", "DistanceField",
           "push_lower_bound", "GRID_OVERESTIMATE"]

QUAD_SEGS = 4  # buffered circles are 16-gons (vertices on the circle)
VISIBILITY_EPS = 1e-7  # m: the region is grown this much for sight-line tests
CHECK_STEP = 0.005  # m: CollisionChecker's default step_translation
PLANNER_MARGIN_FACTOR = math.cos(math.pi / 8)  # polygon obstacles grown with quad_segs=2 reach this * margin

# 16-connected grid moves: the 8 neighbours and the 8 knight moves
_MOVES = [(1, 0), (0, 1), (1, 1), (1, -1), (2, 1), (1, 2), (2, -1), (1, -2)]


def _grid_overestimate() -> float:
    """Worst ratio of a 16-connected grid path to the straight distance: 1 / cos(half the widest
    angle between neighbouring move directions) (between (1, 0) and (2, 1): about 1.0275)."""
    ang = np.unique(np.round(np.mod([math.atan2(sy * dy, sy * dx) for dx, dy in _MOVES for sy in (1, -1)],
                                    2 * math.pi), 12))
    gaps = np.diff(np.concatenate([ang, [ang[0] + 2 * math.pi]]))
    return 1.0 / math.cos(float(gaps.max()) / 2)


GRID_OVERESTIMATE = _grid_overestimate()


# --- one push -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PushReach:
    """The most one push can do under a forward model: ``translation`` (m), the largest change of
    the object's position, and ``rotation`` (rad), the largest |change of orientation|.

    ``frontier`` (optional, (M, 2): translation increasing, rotation decreasing) is the upper
    right edge of the convex hull of what single pushes achieve, (|Δp|, |Δθ|) pairs: a push that
    moves far may turn little. Without it the reach is the rectangle
    [0, translation] x [0, rotation].
    """

    translation: float
    rotation: float
    frontier: np.ndarray | None = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        for name in ("translation", "rotation"):
            v = validate.number(getattr(self, name), f"PushReach.{name}", 0.0, low_open=True,
                                unit="m" if name == "translation" else "rad")
            object.__setattr__(self, name, v)
        f = self.frontier
        if f is None:
            f = np.array([[0.0, self.rotation], [self.translation, self.rotation]])
        f = np.asarray(f, float)
        if f.ndim != 2 or f.shape[1] != 2 or not np.all(np.isfinite(f)) or np.any(f < 0):
            raise InvalidArgument("PushReach.frontier must be (M, 2) non-negative finite (translation, rotation)")
        object.__setattr__(self, "frontier", f)

    def rotation_at(self, translation) -> np.ndarray:
        """The largest mean turn (rad) over pushes whose mean translation is at least
        ``translation`` (m): the convex frontier (a concave, non-increasing function); -inf
        beyond the reach."""
        a = np.asarray(translation, float)
        f = self.frontier
        out = np.interp(a, f[:, 0], f[:, 1], left=f[0, 1])
        return np.where(a > f[-1, 0] * (1 + 1e-12), -np.inf, out)

    def pushes(self, translation: float, rotation: float) -> float:
        """The fewest pushes whose sum of translations reaches ``translation`` (m) and whose sum of
        turns reaches ``rotation`` (rad): the smallest K with ``rotation_at(translation / K) >=
        rotation / K`` (the mean of K pushes lies in the hull of one push's reach)."""
        if math.isinf(translation):
            return math.inf
        tp = math.ceil(max(0.0, translation) / self.translation - 1e-9)
        rp = math.ceil(max(0.0, rotation) / self.rotation - 1e-9)
        k = max(tp, rp)
        if k == 0:
            return 0
        while float(self.rotation_at(translation / k)) < rotation / k - 1e-12:
            k += 1
        return k

    @classmethod
    def of_model(cls, model, spec, bounds, samples: int = 20000, seed: int = 0, margin: float = 1.01,
                 refine: int = 8) -> "PushReach":
        """The reach of ``model`` (a model or a shipped name) for object ``spec`` within push
        ``bounds`` (a :class:`pokeplan.objects.PushBounds`).

        ``model.predict(spec.features(controls))`` is evaluated on ``samples`` seeded uniform
        controls (s, beta, d) plus a structured set (s on a fine grid and beside every vertex,
        17 beta values from -beta_max to beta_max, d at d_min and d_max); the ``refine`` best of
        each kind are polished by a bounded Nelder-Mead search. The maxima of hypot(dx, dy) and
        |dθ| are scaled by ``margin``: a sampled maximum can miss the true maximum slightly, and
        the margin makes that unlikely to matter. With the refinement the maxima of the shipped
        models agree to five digits from 2 000 to 200 000 samples and across seeds
        (``experiments/lower_bounds.py``, "reach_stability" in its JSON); the default 1 % margin
        is far above that spread. The ``frontier`` is the upper right hull of all evaluated
        pushes, scaled by the same margin. ``refine=0`` skips the polishing (fast: about 30 ms
        for the shipped networks; an optimiser's pruning uses that with a larger margin). The model is called as the planner calls it
        (the planner clips s below 1 the same way).
        """
        from scipy.optimize import minimize

        from .model import load_model

        model = load_model(model)
        if not isinstance(spec, ObjectSpec):
            raise InvalidArgumentType(f"spec must be an ObjectSpec, got {type(spec).__name__}")
        if not isinstance(bounds, PushBounds):
            raise InvalidArgumentType(f"bounds must be a PushBounds, got {type(bounds).__name__}")
        samples = validate.integer(samples, "samples", 1, 10_000_000)
        seed = validate.seed(seed)
        margin = validate.number(margin, "margin", 1.0)
        refine = validate.integer(refine, "refine", 0, 1000)
        low = np.asarray(bounds.low, float)
        high = np.asarray(bounds.high, float)
        top_s = np.nextafter(1.0, 0.0)
        rng = np.random.default_rng(seed)
        uniform = low + (high - low) * rng.random((samples, 3))
        c = spec.contour
        vertex_s = c.cumulative[:-1] / c.perimeter
        s_grid = np.unique(np.concatenate([np.linspace(0.0, 1.0, 256, endpoint=False),
                                           np.mod(vertex_s + 1e-6, 1.0), np.mod(vertex_s - 1e-6, 1.0)]))
        betas = np.linspace(low[1], high[1], 17)
        ds = np.array([low[2], high[2]])
        grid = np.stack(np.meshgrid(s_grid, betas, ds, indexing="ij"), axis=-1).reshape(-1, 3)
        controls = np.vstack([uniform, grid])
        controls[:, 0] = np.minimum(controls[:, 0], top_s)

        def disp(u):
            return model.predict(spec.features(u))

        d = disp(controls)
        trans = np.hypot(d[:, 0], d[:, 1])
        rot = np.abs(d[:, 2])
        best_t, best_r = float(trans.max()), float(rot.max())
        points = [np.column_stack([trans, rot])]
        box = list(zip(low, np.minimum(high, [top_s, high[1], high[2]])))
        for values, col in ((trans, 0), (rot, 1)):
            for i in np.argsort(values)[::-1][:refine]:
                def f(u, col=col):
                    dd = disp(np.asarray(u, float)[None])[0]
                    return -(math.hypot(dd[0], dd[1]) if col == 0 else abs(dd[2]))

                # derivative-free: the float32 network makes finite-difference gradients noise
                res = minimize(f, controls[i], method="Nelder-Mead", bounds=box,
                               options={"maxfev": 200, "xatol": 1e-6, "fatol": 1e-9})
                dd = disp(np.clip(np.asarray(res.x, float), low, [top_s, high[1], high[2]])[None])[0]
                best_t = max(best_t, math.hypot(dd[0], dd[1]))
                best_r = max(best_r, abs(dd[2]))
                points.append(np.array([[math.hypot(dd[0], dd[1]), abs(dd[2])]]))
        return cls(best_t * margin, best_r * margin, margin * _upper_right_hull(np.vstack(points)))


# --- geometry -----------------------------------------------------------------------------------
def _upper_right_hull(points: np.ndarray) -> np.ndarray:
    """The upper right chain of the convex hull of (translation, rotation) points (N, 2), from the
    point of largest rotation (and, among those, largest translation) to the point of largest
    translation (largest rotation among those): translation increasing, rotation decreasing."""
    from scipy.spatial import ConvexHull

    p = np.vstack([points, [[0.0, 0.0]]])
    hull = p[ConvexHull(p).vertices]  # counter-clockwise
    top = int(np.lexsort((hull[:, 0], hull[:, 1]))[-1])  # max rotation, then max translation
    right = int(np.lexsort((hull[:, 1], hull[:, 0]))[-1])  # max translation, then max rotation
    chain = [top]
    i = top
    while i != right:  # clockwise from the top to the right: the upper right edge
        i = (i - 1) % len(hull)
        chain.append(i)
    return hull[chain]


def inscribed_radius(contour) -> float:
    """Radius (m) of the largest disc centred at the object-frame origin (the footprint's
    centroid, the pose's reference point) inside the footprint: the distance from the origin to
    the nearest edge. ``contour`` is a Contour, an ObjectSpec or (M, 2) vertices. Wherever the
    footprint is free and inside the workspace, so is this disc."""
    c = as_contour(contour, vertices=True)
    r = float(np.min(-np.einsum("mk,mk->m", c.vertices, c.edge_normals)))
    if not r > 0:
        raise InvalidArgument("contour: the origin (the pose's reference point) must lie inside the footprint")
    return r


def _radius(value, name: str) -> float:
    return validate.number(value, name, 0.0, unit="m")


def _footprints(scene: Scene) -> np.ndarray:
    """The obstacles' footprints as an object array of shapely Polygons."""
    out = np.empty(len(scene.obstacles), dtype=object)
    out[:] = [Polygon(np.asarray(o.footprint, float)) for o in scene.obstacles]
    return out


def free_region(scene, radius: float, obstacle_radius: float | None = None):
    """Where a disc of ``radius`` (m) centred there fits: the workspace rectangle shrunk by
    ``radius`` minus every obstacle footprint buffered by ``obstacle_radius`` (default
    ``radius``). A shapely (Multi)Polygon, possibly empty. Round buffers with vertices on the
    arc (16-gons): the result is a slight superset of the true region."""
    scene = load_scene(scene)
    radius = _radius(radius, "radius")
    orad = radius if obstacle_radius is None else _radius(obstacle_radius, "obstacle_radius")
    x0, x1, y0, y1 = scene.workspace
    if x0 + radius >= x1 - radius or y0 + radius >= y1 - radius:
        return Polygon()
    rect = shapely.box(x0 + radius, y0 + radius, x1 - radius, y1 - radius)
    if not scene.obstacles:
        return rect
    polys = _footprints(scene)
    grown = shapely.buffer(polys, orad, quad_segs=QUAD_SEGS) if orad > 0 else polys
    return rect.difference(shapely.union_all(grown))


def _point(p, name: str) -> np.ndarray:
    try:
        a = np.asarray(p, dtype=float)
    except (TypeError, ValueError):
        raise InvalidArgumentType(f"{name} must be a point (x, y) in meters") from None
    if a.shape not in ((2,), (3,)) or not np.all(np.isfinite(a)):
        raise InvalidArgument(f"{name} must be a finite point (x, y) (or a pose (x, y, theta)), got {p!r:.60}")
    return a[:2]


def _reflex_vertices(region):
    """Vertices (K, 2) of the region where its interior angle exceeds 180 degrees (with their ring
    neighbours (K, 2) before and after): only these can be bends of a shortest path."""
    pts, prev, nxt = [], [], []
    for poly in getattr(region, "geoms", [region]):
        if poly.is_empty or not isinstance(poly, Polygon):
            continue
        poly = orient(poly, 1.0)  # exterior CCW, holes CW: the region lies left of every ring
        for ring in (poly.exterior, *poly.interiors):
            v = np.asarray(ring.coords)[:-1]
            if len(v) < 3:
                continue
            p, n = np.roll(v, 1, axis=0), np.roll(v, -1, axis=0)
            e1, e2 = v - p, n - v
            cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
            scale = np.hypot(*e1.T) * np.hypot(*e2.T)
            keep = cross <= 1e-9 * scale  # right turns (and near-straight ones, to be safe)
            pts.append(v[keep])
            prev.append(p[keep])
            nxt.append(n[keep])
    if not pts:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(pts), np.concatenate(prev), np.concatenate(nxt)


def _tangent(u, p, n, d):
    """True where the line from vertex u (K, 2) along d (K, 2) leaves both ring neighbours p, n on
    one side (a shortest path only bends at a vertex along such a line)."""
    def side(w):
        rel = w - u
        c = d[..., 0] * rel[..., 1] - d[..., 1] * rel[..., 0]
        return c / np.maximum(np.hypot(d[..., 0], d[..., 1]) * np.hypot(rel[..., 0], rel[..., 1]), 1e-300)

    s1, s2 = side(p), side(n)
    eps = 1e-9
    return ~(((s1 > eps) & (s2 < -eps)) | ((s1 < -eps) & (s2 > eps)))


def _geodesic(region, a: np.ndarray, b: np.ndarray) -> float:
    """Shortest path length from a to b inside ``region`` (visibility graph, Dijkstra); the
    straight distance where a or b lies outside it; inf where they are not connected."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    straight = float(np.hypot(*(b - a)))
    if region.is_empty:
        return straight
    vis = region.buffer(VISIBILITY_EPS, quad_segs=1)
    shapely.prepare(vis)
    if not (vis.covers(Point(a)) and vis.covers(Point(b))):
        return straight
    if straight == 0.0 or vis.covers(LineString([a, b])):
        return straight
    v, vp, vn = _reflex_vertices(region)
    k = len(v)
    if k == 0:
        return math.inf
    # candidate edges: vertex-vertex (tangent at both ends), a-vertex and vertex-b (tangent at the vertex)
    i, j = np.triu_indices(k, 1)
    d = v[j] - v[i]
    ok = _tangent(v[i], vp[i], vn[i], d) & _tangent(v[j], vp[j], vn[j], -d)
    i, j = i[ok], j[ok]
    ends = np.arange(k)
    ka = _tangent(v, vp, vn, v - a)
    kb = _tangent(v, vp, vn, v - b)
    nodes = np.vstack([v, a, b])
    src = np.concatenate([i, np.full(int(ka.sum()), k), ends[kb]])
    dst = np.concatenate([j, ends[ka], np.full(int(kb.sum()), k + 1)])
    segs = np.stack([nodes[src], nodes[dst]], axis=1)
    seen = shapely.covered_by(shapely.linestrings(segs), vis)
    src, dst = src[seen], dst[seen]
    w = np.hypot(*(nodes[dst] - nodes[src]).T)
    keep = w > 0
    g = coo_matrix((w[keep], (src[keep], dst[keep])), shape=(k + 2, k + 2)).tocsr()
    dist = dijkstra(g, directed=False, indices=k)
    return float(dist[k + 1])


def geodesic_length(scene, a, b, radius: float, obstacle_radius: float | None = None) -> float:
    """Exact length (m) of the shortest path from point ``a`` to point ``b`` (x, y) inside
    :func:`free_region` (scene, radius, obstacle_radius), by a visibility graph over the region's
    reflex vertices and Dijkstra. Where a or b lies outside the region the result is the
    straight distance |a - b| (still a lower bound of any path); where the region does not
    connect them, ``math.inf``. Computed afresh on every call (nothing is cached)."""
    region = free_region(scene, radius, obstacle_radius)
    return _geodesic(region, _point(a, "a"), _point(b, "b"))


# --- a distance field for one goal ------------------------------------------------------------------
class DistanceField:
    """A lower bound (m) on the free path length from any point to ``goal_xy``, on a grid.

    Grid cells of ``resolution`` (m) cover the workspace; a cell is free when its centre lies in
    the free region grown by half a cell diagonal (so that every cell a free path crosses is
    free). Dijkstra runs from the goal over the free cells with 16-neighbour moves (the 8
    neighbours and the knight moves). A 16-connected grid path is at most
    :data:`GRID_OVERESTIMATE` (about 1.0275) times the straight line it follows, so the grid
    distances are divided by it and one cell diagonal (reaching the goal from its cell) is
    subtracted. A lookup interpolates the four surrounding free cells bilinearly, less the
    weighted distance from the point to them (the true field is 1-Lipschitz), and never falls
    below the straight distance to the goal, which is itself a bound.

    Call it with points (N, 2) (or poses (N, 3)): points whose neighbouring cells are all
    blocked (inside an obstacle, off the table) get the straight distance to the goal; points
    whose cells cannot reach the goal get ``inf``. When the goal itself lies outside the free
    region (no free cell within 1.5 cells of it) the whole field is the straight distance, as
    in :func:`geodesic_length`.

    Caveat: the corrections cover the grid's direction error and its two ends; a path that
    bends round many obstacle corners could in principle lose more than that. The tests check
    the field against :func:`geodesic_length` on the built-in scenes.
    """

    def __init__(self, scene, goal_xy, radius: float, resolution: float = 0.01,
                 obstacle_radius: float | None = None):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        scene = load_scene(scene)
        self.goal = _point(goal_xy, "goal_xy").copy()
        self.radius = _radius(radius, "radius")
        self.obstacle_radius = self.radius if obstacle_radius is None else _radius(obstacle_radius, "obstacle_radius")
        h = validate.number(resolution, "resolution", 1e-4, 1.0, unit="m")
        x0, x1, y0, y1 = scene.workspace
        nx, ny = max(1, math.ceil((x1 - x0) / h - 1e-9)), max(1, math.ceil((y1 - y0) / h - 1e-9))
        if nx * ny > 4_000_000:
            raise InvalidArgument(f"resolution {h:g} m makes {nx * ny} cells over the workspace; use at most 4e6")
        self.resolution, self.origin, self.shape = h, np.array([x0 + h / 2, y0 + h / 2]), (ny, nx)
        grow = h / math.sqrt(2)
        region = free_region(scene, max(self.radius - grow, 0.0), max(self.obstacle_radius - grow, 0.0))
        xs = self.origin[0] + h * np.arange(nx)
        ys = self.origin[1] + h * np.arange(ny)
        gx, gy = np.meshgrid(xs, ys)  # (ny, nx)
        if region.is_empty:
            free = np.zeros((ny, nx), bool)
        else:
            shapely.prepare(region)
            free = shapely.intersects_xy(region, gx.ravel(), gy.ravel()).reshape(ny, nx)
        self.free = free
        ids = np.arange(nx * ny).reshape(ny, nx)
        src, dst, wts = [], [], []
        for dx, dy in _MOVES:
            ya, yb = max(0, -dy), ny - max(0, dy)
            xa, xb = 0, nx - dx
            if ya >= yb or xa >= xb:
                continue
            a = free[ya:yb, xa:xb] & free[ya + dy:yb + dy, xa + dx:xb + dx]
            src.append(ids[ya:yb, xa:xb][a])
            dst.append(ids[ya + dy:yb + dy, xa + dx:xb + dx][a])
            wts.append(np.full(int(a.sum()), h * math.hypot(dx, dy)))
        # the goal joins the free cells within 1.5 cells of it
        n = nx * ny
        near = free & (np.hypot(gx - self.goal[0], gy - self.goal[1]) <= 1.5 * h)
        self.euclidean_only = not near.any()
        src.append(np.full(int(near.sum()), n))
        dst.append(ids[near])
        wts.append(np.hypot(gx[near] - self.goal[0], gy[near] - self.goal[1]))
        w = np.concatenate(wts)
        w = np.maximum(w, 1e-12)  # a cell centre on the goal: keep the edge (a zero is no edge)
        g = coo_matrix((w, (np.concatenate(src), np.concatenate(dst))), shape=(n + 1, n + 1)).tocsr()
        if self.euclidean_only:
            dist = np.full(n, np.inf)
        else:
            dist = dijkstra(g, directed=False, indices=n)[:n]
        values = np.maximum(dist / GRID_OVERESTIMATE - h * math.sqrt(2), 0.0)
        values[~free.ravel()] = np.nan  # blocked cells: no value
        self.values = values.reshape(ny, nx)

    def __call__(self, points) -> np.ndarray:
        """Lower bounds (N,) in meters on the path length from each point (N, 2) to the goal."""
        p = np.asarray(points, dtype=float)
        single = p.ndim == 1
        p = np.atleast_2d(p)
        if p.ndim != 2 or p.shape[1] not in (2, 3):
            raise InvalidArgument(f"points must be (N, 2) positions (or (N, 3) poses), got shape {p.shape}")
        p = p[:, :2]
        straight = np.hypot(p[:, 0] - self.goal[0], p[:, 1] - self.goal[1])
        if self.euclidean_only:
            return straight[0] if single else straight
        h = self.resolution
        ny, nx = self.shape
        u = (p - self.origin) / h
        u = np.where(np.isfinite(u), u, -10.0)
        i0 = np.floor(u[:, 0]).astype(np.int64)
        j0 = np.floor(u[:, 1]).astype(np.int64)
        fx, fy = u[:, 0] - i0, u[:, 1] - j0
        total = np.zeros(len(p))
        weight = np.zeros(len(p))
        offset = np.zeros(len(p))
        any_free = np.zeros(len(p), bool)
        for di, dj, wc in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy),
                           (1, 1, fx * fy)):
            ii, jj = i0 + di, j0 + dj
            inside = (ii >= 0) & (ii < nx) & (jj >= 0) & (jj < ny)
            val = np.full(len(p), np.nan)
            val[inside] = self.values[jj[inside], ii[inside]]
            free = ~np.isnan(val)
            any_free |= free
            finite = free & np.isfinite(val)
            wc = np.maximum(wc, 1e-12)  # a corner with zero weight still counts as a free neighbour
            total[finite] += wc[finite] * val[finite]
            weight[finite] += wc[finite]
            # the field is 1-Lipschitz: a corner's value bounds the point's after adding their distance
            offset[finite] += wc[finite] * h * np.hypot(di - fx[finite], dj - fy[finite])
        out = straight.copy()
        got = weight > 0
        out[got] = np.maximum(straight[got], (total[got] - offset[got]) / weight[got])
        out[any_free & ~got] = np.inf  # only unreachable free cells around it
        return out[0] if single else out


# --- the bound ----------------------------------------------------------------------------------------
def _clearance(scene: Scene, xy: np.ndarray) -> float:
    """Distance (m) from a point to the nearest obstacle footprint (0 inside one; inf for none)."""
    if not scene.obstacles:
        return math.inf
    return float(np.min(shapely.distance(shapely.points(xy), _footprints(scene))))


def push_lower_bound(scene, contour, start, goal, reach: PushReach, position_tolerance: float = 0.02,
                     orientation_tolerance: float = 0.1, margin: float = 0.0,
                     check_step: float = CHECK_STEP) -> dict:
    """A lower bound on the pushes any valid plan from ``start`` to ``goal`` (poses (x, y, θ))
    needs, for an object with footprint ``contour`` (Contour, ObjectSpec or vertices) whose
    pushes reach at most ``reach``, in ``scene`` (a Scene, built-in name, path or None).

    ``margin`` (m) is the planner's ``obstacle_margin``: the plan (not the start or goal) keeps
    that far from obstacles; the obstacles are grown by it (times cos(π/8), what the planner's
    polygon inflation guarantees), the walls are not. ``check_step`` is the collision checker's
    interpolation step (m).

    Why it is a bound: every push moves the centre by at most ``reach.translation`` along a
    straight segment between consecutive poses, and the planner checks the object swept along
    it, so the polyline of centres stays where the inscribed disc fits (see the module notes
    for the exact region) and is at least the geodesic ``path_length_m`` minus the goal's
    position tolerance; every push turns the object by at most ``reach.rotation``, and the
    turns add up to at least |wrap(goal θ - start θ)| minus the orientation tolerance.

    Returns ``bound`` (``joint_pushes``: the fewest pushes whose mean demand, (path - tolerance,
    turn - tolerance) / K, one push's reach hull covers (:meth:`PushReach.pushes`); at least
    ``translation_pushes`` and ``rotation_pushes``, the two ceilings alone; ``math.inf`` when
    the region does not connect start and goal), ``path_length_m``, ``path_metric``
    ("geodesic" or "euclidean", the fallback where start or goal lies outside the region),
    ``rotation_rad``, ``inscribed_radius_m``, ``obstacle_radius_m`` (the obstacle buffer of the
    region searched), ``reach_translation_m`` and ``reach_rotation_rad``.
    """
    scene = load_scene(scene)
    c = as_contour(contour, vertices=True)
    start = validate.pose(start, "start")
    goal = validate.pose(goal, "goal")
    if not isinstance(reach, PushReach):
        raise InvalidArgumentType(f"reach must be a PushReach, got {type(reach).__name__}")
    ptol = validate.number(position_tolerance, "position_tolerance", 0.0, unit="m")
    otol = validate.number(orientation_tolerance, "orientation_tolerance", 0.0, unit="rad")
    margin = validate.number(margin, "margin", 0.0, unit="m")
    step = validate.number(check_step, "check_step", 0.0, low_open=True, unit="m")
    r = inscribed_radius(c)
    rho = r + margin * PLANNER_MARGIN_FACTOR  # every checked pose of the plan is this far from obstacles
    straight = float(math.hypot(goal[0] - start[0], goal[1] - start[1]))
    path, metric, orad = straight, "euclidean", float("nan")
    ends = np.array([start[:2], goal[:2]])
    if bool(np.all(scene.contains(ends, margin=r))):
        ds = min(_clearance(scene, start[:2]), rho)
        dg = min(_clearance(scene, goal[:2]), rho)
        if min(ds, dg) >= r * (1 - 1e-9):
            # chords between checked poses (step), from the start (step) and to the goal (tolerance)
            b2 = min(rho ** 2 - step ** 2 / 4, ds ** 2 - step ** 2 / 4, dg ** 2 - ptol ** 2 / 4)
            if b2 > 0:
                orad = math.sqrt(b2)
                path = _geodesic(free_region(scene, r, orad), start[:2], goal[:2])
                metric = "geodesic"
    rotation = float(abs(se2.angle_difference(goal[2], start[2])))
    if math.isinf(path):
        tp = math.inf
    else:
        tp = max(0, math.ceil(max(0.0, path - ptol) / reach.translation - 1e-9))
    rp = max(0, math.ceil(max(0.0, rotation - otol) / reach.rotation - 1e-9))
    joint = reach.pushes(max(0.0, path - ptol), max(0.0, rotation - otol))
    return {"bound": joint, "path_length_m": path, "path_metric": metric, "rotation_rad": rotation,
            "translation_pushes": tp, "rotation_pushes": rp, "joint_pushes": joint, "inscribed_radius_m": r,
            "obstacle_radius_m": orad, "reach_translation_m": reach.translation,
            "reach_rotation_rad": reach.rotation}
