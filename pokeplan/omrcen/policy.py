"""Omrčen et al.'s "pushing to a desired location" as a reactive policy (section IV).

``OmrcenPolicy`` follows the protocol of :func:`pokeplan.policies.run_policy`:
``name = "omrcen"`` and ``next_push(pose, goal) -> (Push, target pose)``, world frame, meters and
radians. Each step is the paper's feedback loop: the desired motion is the direction from the
object's centre to the goal location (turned into the object frame), the inverse problem
(:func:`pokeplan.omrcen.inverse.solve_inverse`) picks the contact point and push angle, and the
pusher travels a fixed ``step`` along that direction (5 cm by default, inside exploration's 1-8 cm;
3 cm took about 1.5 times as many pushes to the same goals); the next observation starts the next step. Near the goal the stroke is shortened so
that the predicted motion does not overshoot (``distance / predicted translation per meter``,
at least ``bounds.d_min``): the paper modulates the amplitude "by requiring a stronger (or
faster) pushing action".

Orientation: the paper moves an object to a location only, and so does task ``"reposition"``:
the goal's angle is ignored. Beyond the paper, tasks ``"reorient"`` and ``"both"`` use the same
equation 1 with a desired pure rotation ``X_des = (0, 0, ±1)`` (the largest normalised rotation
the network knows, the predicted translation penalised with weight ``turn_translation_weight``),
its stroke sized to turn by the remaining angle error at the predicted rate (at most ``step``);
``"both"`` moves to the location first and turns once the centre is within
``position_tolerance``, as the GRP baseline does. Obstacles are ignored.

``push_in_direction(pose, direction)`` is the single step for a desired world direction, without
a goal.

**Pushing over a table edge** (the paper's section V: push the object to the rim so that it
overhangs and becomes graspable): give ``overhang=`` an edge goal (duck-typed like
:class:`pokeplan.search.goal.OverhangGoal`: ``edge`` "+x" / "-x" / "+y" / "-y", ``overhang``,
``com_margin``, ``pose``, ``overhangs(poses)`` and ``com_inside(poses)``). Then ``next_push``
ignores its ``goal`` argument and aims at a goal *location* recomputed from every observation: the
centre moved straight towards the edge to the middle of the band where, at the object's current
orientation, the footprint overhangs by at least ``overhang`` and the centre of mass stays
``com_margin`` inside; those pushes also ask for no rotation (W's rotation weight
``edge_rotation_weight``), so as to keep the orientation. The band's width depends on the
orientation only; where it is narrower than ``edge_min_width`` of its widest (the footprint is too
short along the edge's normal), the object is turned (the equation-1 turn above) towards the
nearest orientation whose band is at least ``edge_turn_width`` of the widest. While the centre is
farther than ``edge_approach`` from the goal's representative location ``goal.pose`` along the
edge's normal, it is first pushed straight towards that line (direction only, any orientation):
long approaches go best that way, and the turns happen near the edge, where few pushes follow them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import se2
from ..errors import InvalidArgument, InvalidArgumentType, PokeplanError
from ..model import ModelError, default_models_dir
from ..objects import ObjectSpec, Push, PushBounds, load_object
from ..validate import number
from .inverse import InverseSolution, solve_inverse
from .network import OmrcenNetwork

__all__ = ["OmrcenPolicy", "default_model_path", "load_default_model", "TASKS"]

TASKS = ("reposition", "reorient", "both")
DEFAULT_MODEL = "omrcen.safetensors"


def default_model_path() -> Path:
    """The shipped network: ``omrcen.safetensors`` in :func:`pokeplan.model.default_models_dir`
    (made by ``python experiments/omrcen_train.py``)."""
    return default_models_dir() / DEFAULT_MODEL


def load_default_model() -> OmrcenNetwork:
    """The shipped network; a one-line ModelError naming the script that makes it when it is missing."""
    path = default_model_path()
    if not path.is_file():
        raise ModelError(f"the shipped Omrčen model {path} does not exist; make it with "
                         "python experiments/omrcen_train.py (or give a model file)")
    return OmrcenNetwork.load(path)


class OmrcenPolicy:
    """The Omrčen pushing rule, closed loop, for one object.

    Args:
        spec: the object (an ObjectSpec, a built-in name or a TOML path); only its footprint is used.
        task: "reposition" (the paper: goal location only), "reorient" or "both".
        model: an OmrcenNetwork or a file path; None loads the shipped ``models/omrcen.safetensors``.
        step: the push length (m). position_tolerance: "both" turns once this close (m).
        rotation_weight: W's rotation weight while repositioning (0: direction only, the paper).
        turn_translation_weight: W's translation weights while turning.
        starts: the inverse problem's refined starts.
    """

    name = "omrcen"

    def __init__(self, spec, task: str = "both", model=None, step: float = 0.05, position_tolerance: float = 0.05,
                 rotation_weight: float = 0.0, turn_translation_weight: float = 0.5, pusher_radius: float = 0.01,
                 clearance: float = 0.005, bounds: PushBounds = PushBounds(), starts: int = 4, overhang=None,
                 edge_rotation_weight: float = 1.0, edge_min_width: float = 0.3, edge_turn_width: float = 0.95,
                 edge_approach: float = 0.1):
        if task not in TASKS:
            raise PokeplanError(f"unknown task {task!r:.30}; choose one of {', '.join(TASKS)}")
        if not isinstance(bounds, PushBounds):
            raise InvalidArgumentType(f"bounds must be a PushBounds, got {type(bounds).__name__}")
        self.spec: ObjectSpec = load_object(spec)
        self.task = task
        self.net = load_default_model() if model is None else OmrcenNetwork.load(model)
        self.step = number(step, "step", bounds.d_min, 1.0, unit="m")
        self.position_tolerance = number(position_tolerance, "position_tolerance", 0.0, 10.0, unit="m")
        self.rotation_weight = number(rotation_weight, "rotation_weight", 0.0, 1e6)
        self.turn_translation_weight = number(turn_translation_weight, "turn_translation_weight", 0.0, 1e6)
        self.r = number(pusher_radius, "pusher_radius", 0.0, 0.5, unit="m")
        self.clearance = number(clearance, "clearance", 0.0, 0.5, unit="m")
        self.bounds = bounds
        self.starts = starts
        if overhang is not None and not all(hasattr(overhang, a) for a in ("edge", "overhang", "com_margin", "pose",
                                                                          "overhangs", "com_inside")):
            raise InvalidArgumentType("overhang must be an edge goal like pokeplan.search.goal.OverhangGoal "
                                      "(edge, overhang, com_margin, pose, overhangs(), com_inside())")
        self.overhang = overhang
        self.edge_rotation_weight = number(edge_rotation_weight, "edge_rotation_weight", 0.0, 1e6)
        self.edge_min_width = number(edge_min_width, "edge_min_width", 0.0, 1.0)
        self.edge_turn_width = number(edge_turn_width, "edge_turn_width", self.edge_min_width, 1.0)
        self.edge_approach = number(edge_approach, "edge_approach", 0.0, 10.0, unit="m")
        if overhang is not None:
            # the band's width (m) against the orientation: 0.5 degree steps
            self._thetas = np.linspace(-math.pi, math.pi, 720, endpoint=False)
            lo, hi = self._band(np.column_stack([np.zeros((720, 2)), self._thetas]))
            self._widths = hi - lo
            if self._widths.max() < 1e-4:  # no band wider than 0.1 mm at any orientation
                raise InvalidArgument(f"no orientation of {self.spec.name} overhangs the edge by "
                                      f"{overhang.overhang:g} m with its centre of mass {overhang.com_margin:g} m inside")
        self.last_solution: InverseSolution | None = None

    # --- one step ----------------------------------------------------------------------------------
    def _push(self, pose, sol: InverseSolution, d: float) -> tuple[Push, np.ndarray]:
        d = float(np.clip(d, self.bounds.d_min, self.step))
        push = self.spec.push_at(pose, (sol.s, sol.beta, d), self.r, self.clearance)
        target = se2.compose(pose, sol.motion * d)
        self.last_solution = sol
        return push, np.asarray(target, float)

    def push_in_direction(self, pose, direction, distance: float | None = None,
                          rotation_weight: float | None = None) -> tuple[Push, np.ndarray]:
        """The push whose predicted motion best follows the world ``direction`` (2,) from ``pose``,
        of length ``step`` (or shorter, so that the predicted translation is ``distance`` m);
        ``rotation_weight`` (default: the policy's) asks for no rotation as well."""
        pose = np.asarray(pose, float).reshape(3)
        try:
            u = np.asarray(direction, float).reshape(2)
        except (TypeError, ValueError):
            raise InvalidArgumentType("direction must be two numbers (x, y)") from None
        if not np.isfinite(u).all() or np.hypot(*u) == 0:
            raise InvalidArgument(f"direction must be a finite, non-zero vector, got {u.tolist()}")
        u_obj = se2.rotate(u / np.hypot(*u), -pose[2])
        sol = solve_inverse(self.net, self.spec.contour, (u_obj[0], u_obj[1], 0.0),
                            (1.0, 1.0, self.rotation_weight if rotation_weight is None else rotation_weight),
                            self.bounds, starts=self.starts)
        speed = float(np.hypot(sol.motion[0], sol.motion[1]))
        d = self.step if distance is None else distance / max(speed, 1e-3)
        return self._push(pose, sol, d)

    def _turn(self, pose, goal) -> tuple[Push, np.ndarray]:
        err = float(se2.angle_difference(goal[2], pose[2]))
        sign = 1.0 if err >= 0 else -1.0
        tw = self.turn_translation_weight
        sol = solve_inverse(self.net, self.spec.contour, (0.0, 0.0, sign), (tw, tw, 1.0), self.bounds,
                            starts=self.starts)
        rate = abs(float(sol.motion[2]))
        return self._push(pose, sol, abs(err) / max(rate, 1e-3))

    def _band(self, poses):
        """Shifts (m) of the centre straight towards the edge between which poses (N, 3) would overhang
        enough (``lo``) with the centre of mass still inside (``hi``)."""
        g = self.overhang
        return g.overhang - g.overhangs(poses), g.com_inside(poses) - g.com_margin

    def edge_location(self, pose) -> np.ndarray | None:
        """For the ``overhang`` goal: the goal location (2,) at the object's current orientation (the
        middle of the band of centre positions, straight towards the edge, that overhang enough with the
        centre of mass inside), or None when this orientation's band is too narrow (see the module)."""
        g = self.overhang
        pose = np.asarray(pose, float).reshape(3)
        lo, hi = (float(v[0]) for v in self._band(pose[None]))
        if hi - lo < self.edge_min_width * float(self._widths.max()) or hi < lo:
            return None
        k, sign = (0 if g.edge[1] == "x" else 1), (1.0 if g.edge[0] == "+" else -1.0)
        target = pose[:2].copy()
        target[k] += sign * 0.5 * (lo + hi)
        return target

    def edge_orientation(self, pose) -> float:
        """The nearest orientation (rad) whose band is at least ``edge_turn_width`` of the widest."""
        ok = self._thetas[self._widths >= self.edge_turn_width * float(self._widths.max())]
        return float(ok[np.argmin(np.abs(se2.angle_difference(ok, float(np.asarray(pose)[2]))))])

    def next_push(self, pose, goal) -> tuple[Push, np.ndarray]:
        """The next push towards ``goal`` (3,) from ``pose`` (3,), and the pose it is predicted to reach
        (with an ``overhang`` goal, ``goal`` is ignored: see the module docstring)."""
        pose = np.asarray(pose, float).reshape(3)
        if self.overhang is not None:
            g = self.overhang
            k = 0 if g.edge[1] == "x" else 1
            if abs(float(g.pose[k]) - pose[k]) > self.edge_approach:  # far: straight towards the edge
                where = pose[:2].copy()
                where[k] = float(g.pose[k])
                d = where - pose[:2]
                return self.push_in_direction(pose, d, distance=float(np.hypot(*d)))
            where = self.edge_location(pose)
            if where is None:
                return self._turn(pose, np.array([0.0, 0.0, self.edge_orientation(pose)]))
            delta = where - pose[:2]
            dist = float(np.hypot(*delta))
            return self.push_in_direction(pose, delta if dist > 1e-9 else np.array([1.0, 0.0]), distance=dist,
                                          rotation_weight=self.edge_rotation_weight)
        goal = np.asarray(goal, float).reshape(3)
        delta = goal[:2] - pose[:2]
        dist = float(np.hypot(*delta))
        if self.task == "reorient" or (self.task == "both" and dist <= self.position_tolerance):
            return self._turn(pose, goal)
        if dist < 1e-9:  # at the goal location already: a full step in any direction would leave it
            delta, dist = np.array([math.cos(pose[2]), math.sin(pose[2])]), 0.0
        return self.push_in_direction(pose, delta, distance=dist)
