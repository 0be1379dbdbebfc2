"""The first solution: Kayser et al.'s RRT variant, then a greedy shortening.

Each iteration draws a target (the goal with probability ``goal_bias``, else a
uniform pose in the workspace), takes the tree's nearest node under the SE(2)
distance and extends it with the :class:`~pokeplan.search.extend.Extender`.
The search stops at the first node inside the goal region.
"""

from __future__ import annotations

import math

import numpy as np

from .extend import Extender
from .problem import SearchProblem
from .tree import Tree

__all__ = ["random_target", "grow", "shorten"]


def random_target(problem: SearchProblem, rng: np.random.Generator) -> np.ndarray:
    """The goal with probability ``goal_bias``, else a uniform pose over the workspace."""
    if rng.random() < problem.options.goal_bias:
        return problem.goal_pose
    x0, x1, y0, y1 = problem.checker.scene.workspace
    return np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-math.pi, math.pi)])


def grow(problem: SearchProblem, tree: Tree, extender: Extender, rng: np.random.Generator, stop) -> int:
    """Grow ``tree`` until a node lies in the goal region; returns it, or -1 when ``stop()`` or the
    options' iteration or node budget ends the search first."""
    o = problem.options
    if problem.goal.contains(tree.states[:1])[0]:
        return 0
    iterations = 0
    while not stop():
        if o.max_iterations is not None and iterations >= o.max_iterations:
            break
        if o.max_nodes is not None and tree.n >= o.max_nodes:
            break
        iterations += 1
        target = random_target(problem, rng)
        idx = extender.extend(tree, tree.nearest(target, o.orientation_weight), target)
        if idx >= 0 and problem.goal.contains(tree.states[idx:idx + 1])[0]:
            return idx
    return -1


def greedy_branch(problem: SearchProblem, tree: Tree, extender: Extender, node: int, pushes: int, stop,
                  target=None) -> int:
    """Up to ``pushes`` extensions from ``node``, every one towards ``target`` (default: the goal);
    returns the node that reached the goal region, or -1."""
    target = problem.goal_pose if target is None else target
    cur = node
    for _ in range(pushes):
        if stop():
            return -1
        cur = extender.extend(tree, cur, target)
        if cur < 0:
            return -1
        if problem.goal.contains(tree.states[cur:cur + 1])[0]:
            return cur
    return -1


def shorten(problem: SearchProblem, tree: Tree, extender: Extender, found: int, stop, attempts: int) -> int:
    """Greedy shortening: from the solution's nodes, earliest first, try to reach the goal with
    goal-directed extensions only, in fewer pushes than the solution; keep the first such branch
    and repeat, within ``attempts`` extensions in all. Returns the (possibly new) goal node."""
    budget = [attempts]

    def out_of_budget():
        if budget[0] <= 0 or stop():
            return True
        budget[0] -= 1
        return False

    while found > 0:
        chain = tree.chain(found)
        shorter = -1
        for i, node in enumerate(chain[:-2]):
            shorter = greedy_branch(problem, tree, extender, node, len(chain) - 2 - i, out_of_budget)
            if shorter >= 0 or budget[0] <= 0 or stop():
                break
        if shorter < 0:
            return found
        found = shorter
    return found
