"""Non-planning baselines: the greedy reactive policy (GRP) of the Push-Net paper.

GRP (Li, Hsu and Lee, section V-A) assumes the centre of mass is the
geometric centre. Re-positioning: every step pushes 2.5 cm through the
object's centre towards the goal position. Re-orientation: every step pushes
to turn the object 5 degrees in the desired direction, on the contour point
with the longest lever arm about the centre, along the inward normal, for the
distance a rigid rotation about the centre would move that point. Both: a
re-positioning step while the position is outside its tolerance, otherwise a
re-orientation step. GRP ignores obstacles.

Frames: world poses (x, y, theta), meters and radians.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from . import se2
from .errors import PokeplanError
from .execute import ObjectLost, RunRecord, Step
from .objects import ObjectSpec, Push

__all__ = ["GreedyReactivePolicy", "run_policy", "TASKS"]

TASKS = ("reposition", "reorient", "both")


class GreedyReactivePolicy:
    """GRP for one object and one task ("reposition", "reorient" or "both")."""

    name = "grp"

    def __init__(self, spec: ObjectSpec, task: str = "both", pusher_radius: float = 0.01, clearance: float = 0.005,
                 step: float = 0.025, turn: float = math.radians(5.0), position_tolerance: float = 0.05):
        if task not in TASKS:
            raise PokeplanError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
        self.spec, self.task = spec, task
        self.r, self.clearance, self.step, self.turn = pusher_radius, clearance, step, turn
        self.position_tolerance = position_tolerance
        # contour samples for the rotation push: points, inward normals, lever arms (object frame)
        s = np.linspace(0, 1, 400, endpoint=False)
        pts, alpha = spec.contour.point_at(s)
        n = np.column_stack([np.cos(alpha), np.sin(alpha)])
        self._rot = (s, pts, n, pts[:, 0] * n[:, 1] - pts[:, 1] * n[:, 0])  # torque z of a unit push

    def _line_push(self, pose, start_obj, u_obj, distance) -> Push:
        """A Push whose pusher centre moves from start_obj along u_obj (object frame) by distance."""
        start = se2.transform_points(pose, start_obj[None])[0]
        u = se2.rotate(u_obj, pose[2])
        end = start + distance * u
        control = self.spec.controls_from_stroke(pose, start[None], end[None], self.r)[0]
        contact = self.spec.contour.point_at(control[:1])[0][0]
        return Push(control, contact, se2.transform_points(pose, contact[None])[0], u, start, end,
                    start - self.clearance * u)

    def _reposition(self, pose, goal) -> tuple[Push, np.ndarray]:
        d = np.asarray(goal[:2]) - pose[:2]
        u_obj = se2.rotate(d / max(np.linalg.norm(d), 1e-12), -pose[2])
        # slide the pusher along the line through the centre until it touches the contour
        t = np.linspace(-(self.spec.contour.radius + self.r + 0.01), 0.0, 2000)
        centres = t[:, None] * u_obj[None]
        # coming from outside, the first centre within r of the contour is the touching one
        touching = np.flatnonzero(self.spec.contour.boundary_distance(centres) <= self.r)
        start_obj = centres[touching[0]] if len(touching) else centres[-1]
        target = pose.copy()
        target[:2] += min(self.step, np.linalg.norm(d)) * d / max(np.linalg.norm(d), 1e-12)
        return self._line_push(pose, start_obj, u_obj, self.step), target

    def _reorient(self, pose, goal) -> tuple[Push, np.ndarray]:
        err = float(se2.angle_difference(goal[2], pose[2]))
        sign = 1.0 if err > 0 else -1.0
        s, pts, n, torque = self._rot
        i = int(np.argmax(sign * torque))
        lever = abs(float(torque[i]))
        dist = float(np.clip(lever * min(self.turn, abs(err)), 0.003, 0.08))
        target = pose.copy()
        target[2] = se2.wrap_angle(pose[2] + sign * min(self.turn, abs(err)))
        return self._line_push(pose, pts[i] - self.r * n[i], n[i], dist), target

    def next_push(self, pose, goal) -> tuple[Push, np.ndarray]:
        """The next push and the intermediate target pose it aims at."""
        pose, goal = np.asarray(pose, float), np.asarray(goal, float)
        far = math.hypot(goal[0] - pose[0], goal[1] - pose[1]) > self.position_tolerance
        if self.task == "reposition" or (self.task == "both" and far):
            return self._reposition(pose, goal)
        return self._reorient(pose, goal)


def run_policy(policy, observe: Callable, execute: Callable, goal, success: Callable[[np.ndarray], bool],
               max_pushes: int = 25, seed: int = 0) -> RunRecord:
    """Run a reactive policy (``policy.next_push(pose, goal)``) until ``success(pose)`` or the budget."""
    t0 = time.perf_counter()
    goal = np.asarray(goal, float)
    start = pose = np.asarray(observe(), float)
    steps: list[Step] = []
    reason, message = "budget", f"{max_pushes} pushes did not reach the goal"
    while True:
        if success(pose):
            reason, message = "goal_reached", ""
            break
        if len(steps) >= max_pushes:
            break
        push, target = policy.next_push(pose, goal)
        te = time.perf_counter()
        try:
            execute(push)
        except ObjectLost as exc:
            pose = np.asarray(observe(), float)
            steps.append(Step(push, target, pose, False, None, time.perf_counter() - te, 0.0))
            reason, message = "object_lost", str(exc)
            break
        pose = np.asarray(observe(), float)
        steps.append(Step(push, target, pose, False, None, time.perf_counter() - te, 0.0))
    return RunRecord(reason == "goal_reached", reason, start, goal, pose, tuple(steps), (), time.perf_counter() - t0,
                     seed, policy.name, message)
