"""Anytime improvement of a solution: model-based shortcuts and Stable Sparse RRT (SST).

Shortcuts: for nodes i < j of the best path (j > i + 1, farthest j first), push
greedily from node i towards node j's pose; if the branch lands within half the
goal tolerances of a later node m of the path in fewer pushes than the path
takes from i to m, the rest of the path's pushes are replayed from the landing
pose with the model and the collision checks (the landing is never exact), and
a few goal-directed pushes repair the end if it drifted out of the goal region.
The spliced path is kept if it costs less. A branch stops as soon as a lower
bound on its remaining pushes shows it cannot save one.

SST (Li, Littlefield and Bekris 2016): each iteration samples a target, selects
the cheapest active node within ``selection_radius`` of it (the nearest active
node if none is that close), and extends it. A new node must be the cheapest
within its witness ball (radius ``witness_radius``): otherwise it is pruned, and
if it is, the ball's previous representative is deactivated (never selected
again; it stays in the tree, so indices hold). Branch and bound drops nodes
whose cost-to-come plus a lower bound on the pushes to go reaches the best
solution's cost.

Every function takes a ``stop()`` callable and returns the best goal node.
"""

from __future__ import annotations

import numpy as np

from .. import se2
from .extend import Extender
from .problem import SearchProblem
from .rrt import greedy_branch, random_target
from .tree import Tree

__all__ = ["PushesToGo", "shortcut", "sst", "beam", "optimize"]



class PushesToGo:
    """Lower bound on the pushes from poses to the goal region, when no push moves the object more
    than ``translation`` m or turns it more than ``rotation`` rad.

    ``distance(points (N, 2)) -> (N,)`` m is a lower bound on the path length of the
    object's centre to the goal (default: the straight line; a
    :class:`pokeplan.bounds.DistanceField` follows the free space around obstacles).
    Calling it gives the integer bound; :meth:`fraction` the two real-valued terms.
    """

    def __init__(self, goal, translation: float, rotation: float, distance=None):
        self.goal, self.translation, self.rotation, self.distance = goal, translation, rotation, distance
        self.goal_pose = np.asarray(goal.pose, float)

    def fraction(self, poses):
        """(translation pushes, rotation pushes), both (N,) real-valued lower bounds."""
        p = np.atleast_2d(poses)
        dp, da = self.goal.shortfall(p)
        if self.distance is not None:  # the free path around obstacles, for a pose goal
            dp = np.maximum(self.distance(p[:, :2]) - self.goal.position_tolerance, 0.0)
        return dp / self.translation, da / self.rotation

    def __call__(self, poses) -> np.ndarray:
        a, b = self.fraction(poses)
        return np.ceil(np.maximum(a, b) - 1e-9)

    def score(self, poses) -> np.ndarray:
        """A guide for greedy and beam search (not a bound): the larger term, plus a little of the
        smaller so that progress on both counts."""
        a, b = self.fraction(poses)
        return np.maximum(a, b) + 0.25 * np.minimum(a, b)


def _pushes_between(reach, a, b) -> np.ndarray:
    """Lower bound on the pushes from pose a (3,) to poses b (N, 3) under a (translation, rotation) reach."""
    b = np.atleast_2d(b)
    dp = np.hypot(b[:, 0] - a[0], b[:, 1] - a[1])
    da = np.abs(se2.angle_difference(b[:, 2], a[2]))
    return np.maximum(dp / reach[0], da / reach[1])


def _connect(problem, tree, extender, chain, i, j, reach, stop) -> int:
    """Try to replace the path's pushes from chain[i] on with a shorter branch aimed at chain[j];
    returns a new goal node (costs not compared yet) or -1."""
    poses = tree.states[chain]
    tol_p, tol_a = problem.goal.position_tolerance / 2, problem.goal.orientation_tolerance / 2
    k_last = len(chain) - 1
    cur = chain[i]
    for step in range(1, j - i):  # the branch may use at most j - i - 1 pushes to reach node j
        if stop():
            return -1
        cur = extender.extend(tree, cur, poses[j])
        if cur < 0:
            return -1
        here = tree.states[cur]
        if problem.goal.contains(here[None])[0]:
            return cur
        later = np.arange(i + step + 1, k_last + 1)  # path nodes this branch would reach in fewer pushes
        close = ((np.hypot(*(poses[later, :2] - here[:2]).T) <= tol_p)
                 & (np.abs(se2.angle_difference(poses[later, 2], here[2])) <= tol_a))
        if close.any():
            m = int(later[np.argmax(close)])
            end = extender.replay(tree, cur, tree.controls[chain[m + 1:]]) if m < k_last else cur
            if end >= 0 and problem.goal.contains(tree.states[end:end + 1])[0]:
                return end
            spare = (m - i) - step - 1  # pushes the splice saved, less one: what a repair may use
            if end >= 0 and spare > 0:
                return greedy_branch(problem, tree, extender, end, spare, stop)
            return -1
        # give up when even perfect pushes could not reach node j in time
        if step + _pushes_between(reach, here, poses[j:j + 1])[0] > j - i - 1 + 1e-9:
            return -1
    return -1


def shortcut(problem: SearchProblem, tree: Tree, extender: Extender, best: int, stop, reach) -> int:
    """Model-based shortcutting of the path to ``best`` until a full pass finds nothing cheaper or
    ``stop()``; ``reach`` = (translation m, rotation rad) the most one push achieves."""
    improved = True
    while improved and not stop():
        improved = False
        chain = tree.chain(best)
        for i in range(len(chain) - 2):
            for j in range(len(chain) - 1, i + 1, -1):
                new = _connect(problem, tree, extender, chain, i, j, reach, stop)
                if new >= 0 and tree.costs[new] < tree.costs[best] - 1e-9:
                    best, improved = new, True
                    break
                if stop():
                    return best
            if improved:
                break
    return best


class _Witnesses:
    """SST's witness set: one representative (the cheapest node) per ball of radius r."""

    def __init__(self, r: float, w: float):
        self.r, self.w = r, w
        self.poses = np.zeros((0, 3))
        self.reps = np.zeros(0, dtype=int)

    def admit(self, tree: Tree, node: int) -> bool:
        """Place ``node``: True if it represents its ball now (the old representative is deactivated),
        False if the ball holds a node at most as cheap (``node`` is deactivated)."""
        p = tree.states[node]
        if len(self.poses):
            d = np.hypot(self.poses[:, 0] - p[0], self.poses[:, 1] - p[1]) \
                + self.w * np.abs(se2.angle_difference(self.poses[:, 2], p[2]))
            k = int(np.argmin(d))
            if d[k] <= self.r:
                rep = int(self.reps[k])
                if tree.costs[rep] <= tree.costs[node]:
                    tree.active[node] = False
                    return False
                tree.active[rep] = False
                self.reps[k] = node
                return True
        self.poses = np.vstack([self.poses, p])
        self.reps = np.append(self.reps, node)
        return True


def sst(problem: SearchProblem, tree: Tree, extender: Extender, rng: np.random.Generator, best: int, stop,
        pushes_to_go: "PushesToGo", on_solution=None) -> int:
    """Stable Sparse RRT over ``tree`` (keeping its nodes) until ``stop()``; returns the best goal
    node (``best``, -1 for none yet). ``on_solution(node) -> node`` may improve each new best."""
    o = problem.options
    goal = problem.goal
    witnesses = _Witnesses(o.witness_radius, o.orientation_weight)
    best_cost = tree.costs[best] if best >= 0 else np.inf
    bound = tree.costs[:tree.n] + pushes_to_go(tree.states[:tree.n])
    for node in np.argsort(tree.costs[:tree.n], kind="stable"):  # the existing tree, cheapest first
        if bound[node] >= best_cost - 1e-9 and node != best:
            tree.active[node] = False
        elif node != best:
            witnesses.admit(tree, int(node))
    tree.active[0] = True
    while not stop():
        target = random_target(problem, rng)
        node = tree.best_near(target, o.selection_radius, o.orientation_weight)
        new = extender.extend(tree, node, target, max_cost=best_cost)
        if new < 0:
            continue
        c = tree.costs[new]
        if c + pushes_to_go(tree.states[new:new + 1])[0] >= best_cost - 1e-9:
            tree.active[new] = False  # cannot lead to a cheaper plan
            continue
        if not witnesses.admit(tree, new):
            continue
        if goal.contains(tree.states[new:new + 1])[0]:
            tree.active[new] = False  # a goal node is not expanded further
            best = new if on_solution is None else on_solution(new)
            best_cost = tree.costs[best]
    return best


def beam(problem: SearchProblem, tree: Tree, extender: Extender, stop, pushes_to_go: PushesToGo, width: int,
         candidates: int, best_cost: float = np.inf) -> int:
    """Beam search from the root: at every depth, ``candidates`` random pushes from each of the
    ``width`` frontier nodes (half of them long: :meth:`Extender.long_candidates`); the children with the lowest pushes-to-go score (``PushesToGo.score``
    plus the contact-change penalty), at most one per witness ball, that pass the full push check
    form the next frontier. Returns the cheapest goal node of the first depth that reaches the goal
    region, or -1 (also when the depth reaches ``best_cost``: no cheaper plan that way)."""
    o = problem.options
    goal = problem.goal
    frontier = [0]
    depth = 0
    while frontier and not stop():
        depth += 1
        if depth >= best_cost - 1e-9:
            return -1
        nodes, us, xs, ok, change = extender.children(tree, frontier, candidates, long=True)
        if ok is None:
            return -1
        ok &= depth + pushes_to_go(xs) < best_cost - 1e-9
        nodes, us, xs = nodes[ok], us[ok], xs[ok]
        fs = pushes_to_go.score(xs) + o.contact_weight * change[ok]
        chosen: list[int] = []
        kept = np.zeros((0, 3))
        for i in np.argsort(fs, kind="stable"):
            if len(chosen) >= width or stop():
                break
            if len(kept) and np.min(np.hypot(kept[:, 0] - xs[i, 0], kept[:, 1] - xs[i, 1])
                                    + o.orientation_weight * np.abs(se2.angle_difference(kept[:, 2], xs[i, 2]))
                                    ) <= o.witness_radius:
                continue
            new = extender.add_checked(tree, int(nodes[i]), us[i], xs[i])
            if new >= 0:
                chosen.append(new)
                kept = np.vstack([kept, xs[i]])
        at_goal = [c for c in chosen if goal.contains(tree.states[c:c + 1])[0]]
        if at_goal:
            return min(at_goal, key=lambda c: tree.costs[c])
        frontier = chosen
    return -1


def optimize(problem: SearchProblem, tree: Tree, extender: Extender, rng: np.random.Generator, best: int, stop,
             reach, pushes_to_go: PushesToGo) -> int:
    """Improve the solution ending at ``best`` with the options' optimizer until ``stop()``; the
    returned goal node never costs more than ``best``.

    "shortcut": shortcut the first solution until no shortcut helps. "sst": SST until the
    budget ends. "beam": beam searches of width 4, 8, 16, ... (4 k candidates per node) until
    the budget ends or the width passes 1024. "all": the beam searches, each better plan
    shortcut, then SST (shortcutting every better plan) for the rest of the budget.
    """
    name = problem.options.optimizer
    polish = name == "all"

    def improve(node):
        return shortcut(problem, tree, extender, node, stop, reach) if polish else node

    if name == "shortcut":
        return shortcut(problem, tree, extender, best, stop, reach)
    if name in ("beam", "all"):
        width, candidates = 4, 4 * problem.options.k
        while not stop() and width <= 1024:
            found = beam(problem, tree, extender, stop, pushes_to_go, width, candidates, tree.costs[best])
            if found >= 0 and tree.costs[found] < tree.costs[best]:
                best = improve(found)
            width *= 2
    if name in ("sst", "all"):
        best = sst(problem, tree, extender, rng, best, stop, pushes_to_go, on_solution=improve if polish else None)
    return best
