"""Push-Net as a policy (the paper's greedy use) and as a scorer inside the Kayser planner.

Policy, per step (Li, Hsu and Lee, section V-A): the next intermediate target
is the current pose moved 2.5 cm towards the goal position and/or turned 5
degrees towards the goal orientation; 1000 candidates sampled on the current
mask are scored in batches with the LSTM state held fixed; the one with the
smallest SIM summed over the task's dimensions (all three for "both", x-y for
"reposition", w for "reorient") is executed, and the LSTM state advances with
it.

Scorer: in the Kayser planner's extension step the k candidate pushes are
ranked by Push-Net's SIM against an intermediate target towards the sampled
state, instead of by the forward model's predicted distance (the model still
propagates the chosen push). Its LSTM state is the one the executed pushes
left (:meth:`PushNetScorer.advance`), held fixed while planning.

The mask view is centred on the object's current position, axes aligned
with the world, 3 mm per pixel (see :mod:`pokeplan.pushnet.masks`).
"""

from __future__ import annotations

import math

import numpy as np

from .. import se2
from ..errors import PokeplanError
from ..objects import ObjectSpec
from .masks import MaskView, controls_to_pixel_actions, pixel_actions_to_controls, render_mask, sample_actions

__all__ = ["PushNetPolicy", "PushNetScorer", "intermediate_target"]

_TASK_DIMS = {"both": [0, 1, 2], "reposition": [1, 2], "reorient": [0]}


def intermediate_target(pose, goal, task: str = "both", step: float = 0.025, turn: float = math.radians(5)):
    """The next target pose: ``step`` m towards the goal position and/or ``turn`` rad towards its angle."""
    pose, goal = np.asarray(pose, float), np.asarray(goal, float)
    t = pose.copy()
    if task != "reorient":
        d = goal[:2] - pose[:2]
        n = float(np.hypot(*d))
        if n > 1e-12:
            t[:2] += min(step, n) * d / n
    if task != "reposition":
        e = float(se2.angle_difference(goal[2], pose[2]))
        t[2] = se2.wrap_angle(pose[2] + math.copysign(min(turn, abs(e)), e))
    return t


class PushNetPolicy:
    """The Push-Net greedy policy for one object and task; holds the LSTM state of its run."""

    name = "pushnet"

    def __init__(self, net, spec: ObjectSpec, task: str = "both", scale: float = 0.003, candidates: int = 1000,
                 batch: int = 250, seed: int = 0, pusher_radius: float = 0.01, clearance: float = 0.005):
        if task not in _TASK_DIMS:
            raise PokeplanError(f"unknown task {task!r}")
        self.net, self.spec, self.task = net, spec, task
        self.scale, self.candidates, self.batch = scale, candidates, batch
        self.rng = np.random.default_rng(seed)
        self.r, self.clearance = pusher_radius, clearance
        self.state = None

    def next_push(self, pose, goal):
        """The chosen push and the intermediate target it aims at; advances the LSTM state."""
        pose = np.asarray(pose, float)
        target = intermediate_target(pose, goal, self.task)
        view = MaskView((float(pose[0]), float(pose[1])), self.scale)
        cur, tgt = render_mask(self.spec, pose, view), render_mask(self.spec, target, view)
        actions = sample_actions(cur, self.candidates, self.rng)
        controls = pixel_actions_to_controls(self.spec, pose, actions, view)
        keep = np.flatnonzero(np.isfinite(controls[:, 0]) & (controls[:, 2] > 1e-4))
        actions, controls = actions[keep], controls[keep]
        dims = _TASK_DIMS[self.task]
        best, best_score, best_res, best_j = None, math.inf, None, 0
        for i in range(0, len(actions), self.batch):
            res = self.net.score(cur, tgt, actions[i:i + self.batch], self.state)
            score = res.sim[:, dims].sum(axis=1)
            j = int(np.argmin(score))
            if score[j] < best_score:
                best, best_score, best_res, best_j = i + j, float(score[j]), res, j
        self.state = best_res.state_after(best_j)
        return self.spec.push_at(pose, controls[best], self.r, self.clearance), target


class PushNetScorer:
    """Ranks candidate controls by Push-Net's SIM towards a target (lower is better)."""

    def __init__(self, net, spec: ObjectSpec, scale: float = 0.003):
        from ..objects import load_object
        from ..validate import number
        from . import load

        self.net, self.spec = load(net), load_object(spec)
        self.scale = number(scale, "scale", 0.0005, 0.05, unit="m per pixel")
        self.state = None

    def rank(self, pose, target, controls) -> np.ndarray:
        """SIM sums (k,) of controls (k, 3) at ``pose`` for a step towards ``target``."""
        pose = np.asarray(pose, float)
        view = MaskView((float(pose[0]), float(pose[1])), self.scale)
        step = intermediate_target(pose, target, "both")
        cur, tgt = render_mask(self.spec, pose, view), render_mask(self.spec, step, view)
        actions = controls_to_pixel_actions(self.spec, pose, controls, view)
        return self.net.score(cur, tgt, actions, self.state).sim.sum(axis=1)

    def advance(self, pose, control):
        """Move the LSTM state on by a push that was executed at ``pose`` (the goal mask does not
        enter the state, only the current mask and the action)."""
        if not self.net.variant.startswith("push_net") or self.net.variant == "push_net_nomem":
            return
        pose = np.asarray(pose, float)
        view = MaskView((float(pose[0]), float(pose[1])), self.scale)
        cur = render_mask(self.spec, pose, view)
        action = controls_to_pixel_actions(self.spec, pose, np.atleast_2d(control), view)
        self.state = self.net.score(cur, cur, action, self.state).state_after(0)
