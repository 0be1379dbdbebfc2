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
from .errors import MissingDependency
from .objects import ObjectSpec
from .scene import Obstacle, Scene

__all__ = ["CollisionChecker"]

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
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return fcl.Transform(rot, np.array([x, y, z]))


class CollisionChecker:
    """Validity of object poses and pushes in a scene.

    Args:
        scene: workspace and obstacles.
        spec: the object (its contour is the footprint).
        pusher_radius, clearance: as in :class:`pokeplan.world.WorldConfig` (m).
        step_translation, step_rotation: interpolation resolution for pushes.

    The FCL objects are built once here; checks only move them.
    """

    def __init__(self, scene: Scene, spec: ObjectSpec, pusher_radius: float = 0.01, clearance: float = 0.005,
                 step_translation: float = 0.005, step_rotation: float = 0.05):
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
    def _hits(self, body) -> str | None:
        """Name of an obstacle ``body`` collides with, or None."""
        fcl = self._fcl
        if self._manager is not None:
            data = fcl.CollisionData(request=fcl.CollisionRequest(num_max_contacts=1, enable_contact=True))
            self._manager.collide(body, data, fcl.defaultCollisionCallback)
            if not data.result.is_collision:
                return None
            for c in data.result.contacts:
                for geo in (c.o1, c.o2):
                    for ob, o in zip(self._obstacles, self.scene.obstacles):
                        if ob.getCollisionGeometry() is geo:
                            return o.name
            return "an obstacle"
        for ob, o in zip(self._obstacles, self.scene.obstacles):
            if fcl.collide(body, ob, self._req, fcl.CollisionResult()):
                return o.name
        return None

    def in_workspace(self, poses) -> np.ndarray:
        """True where the whole footprint at poses (N, 3) lies inside the workspace."""
        pts = se2.transform_points(np.atleast_2d(poses), self._vertices)  # (N, M, 2)
        return np.all(self.scene.contains(pts), axis=-1)

    def pose_obstacle(self, pose) -> str | None:
        """The obstacle the object at ``pose`` (3,) overlaps, or None."""
        if not self._obstacles:
            return None
        self._object.setTransform(_transform(self._fcl, pose[0], pose[1], pose[2]))
        return self._hits(self._object)

    def pose_valid(self, pose) -> bool:
        """True if the object at ``pose`` is inside the workspace and touches no obstacle."""
        return bool(self.in_workspace(pose)[0]) and self.pose_obstacle(pose) is None

    def poses_valid(self, poses) -> np.ndarray:
        """pose_valid over poses (N, 3) -> (N,) bool."""
        poses = np.atleast_2d(poses)
        ok = self.in_workspace(poses)
        if self._obstacles:
            for i in np.flatnonzero(ok):
                ok[i] = self.pose_obstacle(poses[i]) is None
        return ok

    def pusher_obstacle(self, point) -> str | None:
        """The obstacle a pusher centred at ``point`` (x, y) overlaps, or None."""
        if not self._obstacles:
            return None
        self._pusher.setTransform(_transform(self._fcl, point[0], point[1], 0.0, 0.025))
        return self._hits(self._pusher)

    def sweep_valid(self, start, end) -> bool:
        """True if the pusher swept from ``start`` to ``end`` (x, y) touches no obstacle
        and its centre stays inside the workspace."""
        start, end = np.asarray(start, float), np.asarray(end, float)
        if not (self.scene.contains(start) and self.scene.contains(end)):
            return False
        if not self._obstacles:
            return True
        if self.pusher_obstacle(start) or self.pusher_obstacle(end):
            return False
        v = end - start
        length = float(np.hypot(*v))
        if length < 1e-9:
            return True
        fcl = self._fcl
        box = fcl.CollisionObject(fcl.Box(length, 2 * self.pusher_radius, 0.05),
                                  _transform(fcl, *(start + end) / 2, math.atan2(v[1], v[0]), 0.025))
        return self._hits(box) is None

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
        if not self.poses_valid(self.interpolate(pose, next_pose)).all():
            return False
        st = self.spec.stroke(pose, np.atleast_2d(control), self.pusher_radius, self.clearance)
        return self.sweep_valid(st.prepush[0], st.end[0])

    def why_invalid(self, pose) -> str | None:
        """A sentence saying why the object cannot be at ``pose``, or None if it can."""
        if not self.in_workspace(pose)[0]:
            return "it is (partly) outside the workspace"
        name = self.pose_obstacle(pose)
        return f"it collides with obstacle {name!r}" if name else None
