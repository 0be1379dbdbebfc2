"""Collision checks with python-fcl: object footprints and pusher strokes against a scene.

All obstacles stand on the table and the object and pusher move in the plane,
so every body is a vertical prism: the object is the prism of its convex
contour, the pusher a cylinder of the configured radius, a push stroke the
pusher swept along a segment (a box with a cylinder at each end).

Polarity: every ``*_valid`` function returns True when the configuration is
free (inside the workspace and touching no obstacle).

Pushes are checked at a fixed resolution: the object's pose is interpolated
between the start and the predicted end so that consecutive poses differ by
at most ``step_translation`` (5 mm) and ``step_rotation`` (0.05 rad), and the
pusher's path from the pre-push point to the end of the stroke is checked as
one swept volume.
"""

from __future__ import annotations

import math
import numpy as np

from . import se2
from .errors import InvalidArgument, MissingDependency
from .objects import ObjectSpec
from .scene import Obstacle, Scene

__all__ = ["CollisionChecker"]

_BLOCK = 1 << 18  # point-obstacle-edge pairs per block of the 2-D broad phase (a few MB per array)

def _fcl():
    try:
        import fcl
    except ImportError:  # pragma: no cover
        raise MissingDependency("collision checking needs the 'python-fcl' package") from None
    return fcl


def _prism(fcl, poly: np.ndarray, height: float):
    """An fcl.Convex prism over a convex CCW polygon (M, 2), z from 0 to height."""
    n = len(poly)
    v = np.vstack([np.column_stack([poly, np.zeros(n)]), np.column_stack([poly, np.full(n, height)])])
    faces = [n, *range(n - 1, -1, -1), n, *range(n, 2 * n)]
    for i in range(n):
        j = (i + 1) % n
        faces += [4, i, j, n + j, n + i]
    return fcl.Convex(v, n + 2, np.array(faces, dtype=np.int64))


def _transform(fcl, x, y, yaw, z=0.0):
    """A rotation by ``yaw`` about z (as the quaternion (w, x, y, z), cheaper than a matrix) and a
    translation."""
    return fcl.Transform(np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]), np.array([x, y, z]))


class CollisionChecker:
    """Validity of object poses and pushes in a scene.

    Args:
        scene: workspace and obstacles.
        spec: the object (its contour is the footprint).
        pusher_radius, clearance: as in :class:`pokeplan.worlds.WorldConfig` (m).
        step_translation, step_rotation: interpolation resolution for pushes.
        open_edge: a workspace side ("+x", "-x", "+y", "-y") that is not a wall for the
            object's footprint (the table's edge an object is pushed over: its footprint may
            overhang it); the object's centre of mass must then stay ``com_margin`` (m) inside
            it. The pusher always stays inside the workspace.
        workspace_margin: how far (m) the object's footprint must stay inside the workspace's
            walls (the open edge excepted); the planner's checker keeps plans this far from
            them (:attr:`pokeplan.search.problem.PlannerOptions.workspace_margin`).

    The FCL objects are built once here; checks only move them.
    """

    def __init__(self, scene: Scene, spec: ObjectSpec, pusher_radius: float = 0.01, clearance: float = 0.005,
                 step_translation: float = 0.005, step_rotation: float = 0.05, open_edge: str | None = None,
                 com_margin: float = 0.02, workspace_margin: float = 0.0):
        from .search.goal import EDGES

        if open_edge is not None and open_edge not in EDGES:
            raise InvalidArgument(f"open_edge must be one of {', '.join(EDGES)} or None, got {open_edge!r:.20}")
        self.open_edge, self.com_margin = open_edge, float(com_margin)
        self.workspace_margin = float(workspace_margin)
        fcl = _fcl()
        self._fcl = fcl
        self.scene = scene
        self.spec = spec
        self.pusher_radius = pusher_radius
        self.clearance = clearance
        self.step_translation = step_translation
        self.step_rotation = step_rotation
        self._req = fcl.CollisionRequest()
        self._obstacles = [fcl.CollisionObject(self._geometry(o), self._placement(o)) for o in scene.obstacles]
        self._manager = None
        if len(self._obstacles) >= 4:
            self._manager = fcl.DynamicAABBTreeCollisionManager()
            self._manager.registerObjects(self._obstacles)
            self._manager.setup()
        # a vectorised 2-D broad phase: a body whose bounding circle clears every
        # obstacle footprint needs no FCL query
        fps = [o.footprint for o in scene.obstacles]
        self._edge_a = np.concatenate(fps) if fps else np.zeros((0, 2))  # (E, 2) edge starts, CCW
        self._edge_ab = (np.concatenate([np.roll(f, -1, axis=0) - f for f in fps]) if fps
                         else np.zeros((0, 2)))
        self._edge_len2 = np.sum(self._edge_ab ** 2, axis=1)
        self._edge_starts = np.cumsum([0] + [len(f) for f in fps[:-1]]).astype(np.intp)
        self._object_radius = spec.contour.radius
        h = max(spec.height, 1e-3)
        self._object = fcl.CollisionObject(_prism(fcl, spec.contour.vertices, h), fcl.Transform())
        self._pusher = fcl.CollisionObject(fcl.Cylinder(pusher_radius, 0.05), fcl.Transform())
        self._vertices = spec.contour.vertices

    def _geometry(self, o: Obstacle):
        fcl = self._fcl
        if o.kind == "box":
            return fcl.Box(o.size[0], o.size[1], o.height)
        if o.kind == "cylinder":
            return fcl.Cylinder(o.radius, o.height)
        return _prism(fcl, o.footprint, o.height)

    def _placement(self, o: Obstacle):
        fcl = self._fcl
        if o.kind in ("box", "cylinder"):
            return _transform(fcl, o.center[0], o.center[1], o.yaw, o.height / 2)
        return fcl.Transform()

    # --- single bodies --------------------------------------------------------------------
    def clearance_of(self, points, stop=None) -> np.ndarray | None:
        """Distance (m) from points (N, 2) to the nearest obstacle edge; 0 for points inside one.

        Only a lower bound matters here: a body whose bounding circle around the
        point has a smaller radius is certainly free. Works in blocks of at most
        ``_BLOCK`` point-edge pairs, so memory stays bounded however many
        obstacles a scene has; ``stop()`` is checked between blocks, and a True
        answer ends the call with None.
        """
        p = np.atleast_2d(np.asarray(points, float))
        if not len(self._edge_a):
            return np.full(len(p), np.inf)
        rows = max(1, _BLOCK // len(self._edge_a))
        if len(p) <= rows:
            return self._clearance_block(p)
        out = np.empty(len(p))
        for i in range(0, len(p), rows):
            if stop is not None and i and stop():
                return None
            out[i:i + rows] = self._clearance_block(p[i:i + rows])
        return out

    def _clearance_block(self, p) -> np.ndarray:
        rel = p[:, None, :] - self._edge_a[None]  # (N, E, 2)
        ab = self._edge_ab
        t = np.clip((rel[..., 0] * ab[:, 0] + rel[..., 1] * ab[:, 1]) / self._edge_len2, 0.0, 1.0)
        dx = rel[..., 0] - t * ab[:, 0]
        dy = rel[..., 1] - t * ab[:, 1]
        d = np.sqrt(np.min(dx * dx + dy * dy, axis=1))
        cross = ab[:, 0] * rel[..., 1] - ab[:, 1] * rel[..., 0]  # >= 0 on the inner side of a CCW edge
        inside = np.any(np.minimum.reduceat(cross, self._edge_starts, axis=1) >= 0, axis=1)
        return np.where(inside, 0.0, d)

    def _collides(self, body) -> bool:
        """True if ``body`` touches any obstacle (broad phase when there are many)."""
        fcl = self._fcl
        if self._manager is not None:
            data = fcl.CollisionData(request=self._req)
            self._manager.collide(body, data, fcl.defaultCollisionCallback)
            return bool(data.result.is_collision)
        result = fcl.CollisionResult()  # stays empty until a collision, which ends the loop
        for ob in self._obstacles:
            if fcl.collide(body, ob, self._req, result):
                return True
        return False

    def _hit_name(self, body) -> str | None:
        """Name of the first obstacle ``body`` touches, or None (for messages)."""
        fcl = self._fcl
        for ob, o in zip(self._obstacles, self.scene.obstacles):
            if fcl.collide(body, ob, self._req, fcl.CollisionResult()):
                return o.name
        return None

    def in_workspace(self, poses, com_margin: float | None = None, margin: float | None = None) -> np.ndarray:
        """True where the whole footprint at poses (N, 3) lies inside the workspace, ``workspace_margin``
        inside its walls (with an ``open_edge``: inside it but for that side, and the centre of mass
        ``com_margin`` inside it). The arguments override the checker's com and workspace margins."""
        poses = np.atleast_2d(poses)
        pts = se2.transform_points(poses, self._vertices)  # (N, M, 2)
        m = self.workspace_margin if margin is None else margin
        if self.open_edge is None:
            return np.all(self.scene.contains(pts, m), axis=-1)
        x0, x1, y0, y1 = self.scene.workspace
        lo, hi = np.array([x0 + m, y0 + m]), np.array([x1 - m, y1 - m])
        k, sign = (0 if self.open_edge[1] == "x" else 1), (1.0 if self.open_edge[0] == "+" else -1.0)
        edge = (x1 if sign > 0 else x0) if k == 0 else (y1 if sign > 0 else y0)  # the table's edge itself
        (hi if sign > 0 else lo)[k] = sign * np.inf  # the open side bounds nothing
        inside = np.all((pts >= lo) & (pts <= hi), axis=(-1, -2))
        com = se2.transform_points(poses, np.asarray([self.spec.com_offset], float))[:, 0]  # (N, 2)
        margin = self.com_margin if com_margin is None else com_margin
        return inside & (sign * (edge - com[:, k]) >= margin)

    def _place_object(self, pose):
        self._object.setTransform(_transform(self._fcl, pose[0], pose[1], pose[2]))
        return self._object

    def pose_obstacle(self, pose) -> str | None:
        """The obstacle the object at ``pose`` (3,) overlaps, or None."""
        return self._hit_name(self._place_object(pose)) if self._obstacles else None

    def pose_free(self, pose) -> bool:
        """True if the object at ``pose`` touches no obstacle."""
        if not self._obstacles or self.clearance_of(np.asarray(pose)[:2])[0] > self._object_radius:
            return True
        return not self._collides(self._place_object(pose))

    def pose_valid(self, pose) -> bool:
        """True if the object at ``pose`` is inside the workspace (``workspace_margin`` inside its
        walls) and touches no obstacle."""
        return bool(self.in_workspace(pose)[0]) and self.pose_free(pose)

    def poses_valid(self, poses, stop=None) -> np.ndarray | None:
        """pose_valid over poses (N, 3) -> (N,) bool; None when ``stop()`` said so midway."""
        poses = np.atleast_2d(poses)
        ok = self.in_workspace(poses)
        if self._obstacles:
            clear = self.clearance_of(poses[:, :2], stop)
            if clear is None:
                return None
            near = ok & (clear <= self._object_radius)
            for j, i in enumerate(np.flatnonzero(near)):
                if stop is not None and j % 64 == 63 and stop():
                    return None
                ok[i] = not self._collides(self._place_object(poses[i]))
        return ok

    def pusher_free(self, point) -> bool:
        """True if a pusher centred at ``point`` (x, y) touches no obstacle."""
        if not self._obstacles or self.clearance_of(point)[0] > self.pusher_radius:
            return True
        self._pusher.setTransform(_transform(self._fcl, point[0], point[1], 0.0, 0.025))
        return not self._collides(self._pusher)

    def sweep_valid(self, start, end) -> bool:
        """True if the pusher swept from ``start`` to ``end`` (x, y) touches no obstacle
        and its centre stays inside the workspace."""
        start, end = np.asarray(start, float), np.asarray(end, float)
        if not (self.scene.contains(start) and self.scene.contains(end)):
            return False
        if not self._obstacles:
            return True
        if not (self.pusher_free(start) and self.pusher_free(end)):
            return False
        v = end - start
        length = float(np.hypot(*v))
        if length < 1e-9 or self.clearance_of((start + end) / 2)[0] > length / 2 + self.pusher_radius:
            return True
        fcl = self._fcl
        box = fcl.CollisionObject(fcl.Box(length, 2 * self.pusher_radius, 0.05),
                                  _transform(fcl, *(start + end) / 2, math.atan2(v[1], v[0]), 0.025))
        return not self._collides(box)

    # --- pushes ----------------------------------------------------------------------------------
    def interpolate(self, start, end) -> np.ndarray:
        """Poses (K, 3) from ``start`` to ``end`` (both included) at the check resolution."""
        start, end = np.asarray(start, float), np.asarray(end, float)
        d = se2.relative(start, end)
        steps = max(1, math.ceil(max(math.hypot(d[0], d[1]) / self.step_translation,
                                     abs(d[2]) / self.step_rotation)))
        t = np.linspace(0.0, 1.0, steps + 1)
        dth = se2.angle_difference(end[2], start[2])
        return np.column_stack([start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1]),
                                se2.wrap_angle(start[2] + t * dth)])

    def push_valid(self, pose, control, next_pose) -> bool:
        """True if the push ``control`` (s, beta, d) from ``pose`` to ``next_pose`` is collision-free:
        every interpolated object pose is valid and so is the pusher's path from its pre-push
        point to the end of its stroke (computed at ``pose``)."""
        st = self.spec.stroke(pose, np.atleast_2d(control), self.pusher_radius, self.clearance)
        return self.push_path_valid(pose, next_pose, st.prepush[0], st.end[0])

    def push_valid_from(self, pose, control, next_pose) -> bool:
        """:meth:`push_valid`, but from a ``pose`` that is itself invalid (within a margin, against
        a wall, partly past the workspace's edge: where an executed push left the object) only the
        end pose and the pusher's path must be valid, as the planner judges a plan's first push."""
        if self.pose_valid(pose):
            return self.push_valid(pose, control, next_pose)
        st = self.spec.stroke(pose, np.atleast_2d(control), self.pusher_radius, self.clearance)
        return self.pose_valid(next_pose) and self.sweep_valid(st.prepush[0], st.end[0])

    def push_path_valid(self, pose, next_pose, prepush, end) -> bool:
        """:meth:`push_valid` for a stroke already computed (world pre-push and end points):
        the planner computes the strokes of all its candidates in one call."""
        return self.sweep_valid(prepush, end) and bool(self.poses_valid(self.interpolate(pose, next_pose)[1:]).all())

    def why_invalid(self, pose) -> str | None:
        """A sentence saying why the object cannot be at ``pose``, or None if it can."""
        if not self.in_workspace(pose)[0]:
            if self.workspace_margin > 0 and self.in_workspace(pose, margin=0.0)[0]:
                return f"it is within {self.workspace_margin * 1000:g} mm of the workspace's edge"
            return "it is (partly) outside the workspace"
        name = self.pose_obstacle(pose)
        return f"it collides with obstacle {name!r}" if name else None
