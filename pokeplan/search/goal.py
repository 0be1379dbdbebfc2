"""Goals a plan may end in (world frame, meters, radians).

Every goal offers what the search asks of it: ``contains(poses) -> (N,) bool``,
``distance(poses, orientation_weight) -> (N,)`` (0 inside), ``shortfall(poses)
-> (position m, angle rad)`` (lower bounds on what is missing, for the
optimiser's pushes-to-go), a representative ``pose`` (3,) the search aims its
goal-biased extensions at, and ``position_tolerance`` / ``orientation_tolerance``
(the scale of "close enough" for the optimiser's splices).

:class:`GoalRegion`: a pose with position and orientation tolerances.
:class:`OverhangGoal`: the footprint overhangs a workspace edge by at least a
distance while the centre of mass stays on the table (Omrčen et al.: a flat
object too wide to grasp becomes graspable when part of it sticks out over the
table's edge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from .. import se2, validate
from ..errors import InvalidArgument, InvalidArgumentType
from ..validate import number

__all__ = ["Goal", "GoalRegion", "OverhangGoal", "EDGES"]

EDGES = ("+x", "-x", "+y", "-y")  # the workspace's sides: +x is x = x_max


@runtime_checkable
class Goal(Protocol):
    """What the search needs of a goal (see the module docstring)."""

    pose: tuple
    position_tolerance: float
    orientation_tolerance: float

    def contains(self, poses) -> np.ndarray: ...

    def distance(self, poses, orientation_weight: float) -> np.ndarray: ...

    def shortfall(self, poses) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class GoalRegion:
    """Poses within ``position_tolerance`` (m) and ``orientation_tolerance`` (rad) of ``pose``."""

    pose: tuple[float, float, float]
    position_tolerance: float = 0.02
    orientation_tolerance: float = 0.1

    def __post_init__(self):
        object.__setattr__(self, "pose", tuple(validate.pose(self.pose, "goal")))
        number(self.position_tolerance, "position_tolerance", 0.0, 1.0, low_open=True, unit="m")
        number(self.orientation_tolerance, "orientation_tolerance", 0.0, math.pi, low_open=True, unit="rad")

    def errors(self, poses):
        """Position (m) and orientation (rad) errors of poses (N, 3)."""
        p = np.atleast_2d(poses)
        g = np.asarray(self.pose, float)
        return np.hypot(p[:, 0] - g[0], p[:, 1] - g[1]), np.abs(se2.angle_difference(p[:, 2], g[2]))

    def contains(self, poses):
        dp, da = self.errors(poses)
        return (dp <= self.position_tolerance) & (da <= self.orientation_tolerance)

    def shortfall(self, poses):
        """Position (m) and orientation (rad) still missing to enter the region (0 inside)."""
        dp, da = self.errors(poses)
        return np.maximum(dp - self.position_tolerance, 0.0), np.maximum(da - self.orientation_tolerance, 0.0)

    def distance(self, poses, orientation_weight: float):
        """How far outside the region: excess position + weight * excess angle (0 inside)."""
        dp, da = self.shortfall(poses)
        return dp + orientation_weight * da


@dataclass(frozen=True)
class OverhangGoal:
    """The object's footprint sticks out past workspace edge ``edge`` ("+x", "-x", "+y", "-y")
    by at least ``overhang`` (m), while its centre of mass stays at least ``com_margin`` (m)
    inside the table (the object must not fall).

    ``vertices`` (M, 2) and ``com`` (2,) are the footprint and the centre of mass in the
    object frame (``ObjectSpec.contour.vertices``, ``ObjectSpec.com_offset``); ``workspace``
    the table (x_min, x_max, y_min, y_max). Build one with :meth:`for_object`. The planner
    treats that edge as open for the footprint (not for the pusher, which stays on the table
    side) and the centre of mass as the thing that must stay on the table.
    """

    edge: str
    overhang: float
    workspace: tuple[float, float, float, float]
    vertices: np.ndarray = field(repr=False)
    com: tuple[float, float] = (0.0, 0.0)
    com_margin: float = 0.02
    along: float = 0.0  # where along the edge the representative pose sits (m, world)
    position_tolerance: float = 0.02
    orientation_tolerance: float = math.pi
    pose: tuple = field(init=False, default=(0.0, 0.0, 0.0))

    def __post_init__(self):
        if self.edge not in EDGES:
            raise InvalidArgument(f"edge must be one of {', '.join(EDGES)}, got {self.edge!r:.20}")
        v = np.asarray(self.vertices, float)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3 or not np.all(np.isfinite(v)):
            raise InvalidArgumentType("vertices must be (M, 2) finite points of the footprint (object frame, m)")
        object.__setattr__(self, "vertices", v)
        radius = float(np.max(np.hypot(v[:, 0], v[:, 1])))
        number(self.overhang, "overhang", 0.0, 1.0, low_open=True, unit="m")
        number(self.com_margin, "com_margin", 0.0, 1.0, unit="m")
        x0, x1, y0, y1 = (float(w) for w in self.workspace)
        object.__setattr__(self, "workspace", (x0, x1, y0, y1))
        com = tuple(float(c) for c in self.com)
        object.__setattr__(self, "com", com)
        inner = math.hypot(*com) + self.com_margin  # the centre may come this close to the edge at most
        if self.overhang + inner > radius + 1e-12:
            raise InvalidArgument(f"an overhang of {self.overhang:.3f} m past the edge is out of reach for this "
                                  f"footprint (at most {max(radius - inner, 0):.3f} m with the centre of mass "
                                  f"{self.com_margin:.3f} m on the table)")
        # the representative pose: the footprint's farthest vertex pointed at the edge, centre inside
        axis, sign = self._axis()
        far = int(np.argmax(np.hypot(v[:, 0], v[:, 1])))
        out_angle = {("x", 1): 0.0, ("x", -1): math.pi, ("y", 1): math.pi / 2, ("y", -1): -math.pi / 2}[(axis, sign)]
        theta = se2.wrap_angle(out_angle - math.atan2(v[far, 1], v[far, 0]))
        limit = self._limit()
        depth = radius - (self.overhang + 0.5 * (radius - self.overhang - inner))  # centre this far inside
        lo_along, hi_along = (y0, y1) if axis == "x" else (x0, x1)
        along = float(np.clip(self.along, lo_along + radius, hi_along - radius))
        c = limit - sign * depth
        pose = (c, along, theta) if axis == "x" else (along, c, theta)
        object.__setattr__(self, "pose", tuple(float(p) for p in pose))
        object.__setattr__(self, "along", along)

    @classmethod
    def for_object(cls, spec, edge: str, overhang: float, workspace, com_margin: float = 0.02,
                   along: float = 0.0) -> "OverhangGoal":
        """The goal for an :class:`pokeplan.objects.ObjectSpec`."""
        return cls(edge, overhang, tuple(workspace), spec.contour.vertices, tuple(spec.com_offset), com_margin,
                   along)

    def _axis(self):
        return self.edge[1], (1 if self.edge[0] == "+" else -1)

    def _limit(self) -> float:
        x0, x1, y0, y1 = self.workspace
        return {"+x": x1, "-x": x0, "+y": y1, "-y": y0}[self.edge]

    def overhangs(self, poses) -> np.ndarray:
        """How far (m) the footprint at poses (N, 3) reaches past the edge (negative: short of it)."""
        p = np.atleast_2d(poses)
        pts = se2.transform_points(p, self.vertices)  # (N, M, 2)
        axis, sign = self._axis()
        k = 0 if axis == "x" else 1
        return (sign * (pts[..., k] - self._limit())).max(axis=-1)

    def com_inside(self, poses) -> np.ndarray:
        """How far (m) the centre of mass at poses (N, 3) lies inside the edge (negative: past it)."""
        p = np.atleast_2d(poses)
        c = se2.transform_points(p, np.asarray([self.com]))[:, 0]  # (N, 2)
        axis, sign = self._axis()
        k = 0 if axis == "x" else 1
        return sign * (self._limit() - c[:, k])

    def contains(self, poses) -> np.ndarray:
        return (self.overhangs(poses) >= self.overhang) & (self.com_inside(poses) >= self.com_margin)

    def shortfall(self, poses):
        """Position still missing (m): the centre must come within the footprint's radius of the
        line ``overhang`` past the edge; no orientation is asked for."""
        p = np.atleast_2d(poses)
        radius = float(np.max(np.hypot(self.vertices[:, 0], self.vertices[:, 1])))
        axis, sign = self._axis()
        k = 0 if axis == "x" else 1
        reach = sign * (p[:, k] - self._limit()) + radius  # the farthest any point can stick out
        return np.maximum(self.overhang - reach, 0.0), np.zeros(len(p))

    def distance(self, poses, orientation_weight: float):
        """Missing overhang plus how far the centre of mass is past its margin (m; 0 inside)."""
        return (np.maximum(self.overhang - self.overhangs(poses), 0.0)
                + np.maximum(self.com_margin - self.com_inside(poses), 0.0))

    def to_dict(self) -> dict:
        return {"type": "overhang", "edge": self.edge, "overhang": self.overhang, "com_margin": self.com_margin,
                "pose": list(self.pose)}
