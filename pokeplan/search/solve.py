"""One search from start to goal: the first solution, its shortening, and optionally the optimiser."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .extend import Extender
from .optimize import PushesToGo, optimize
from .problem import SearchProblem
from .rrt import grow, shorten
from .tree import Tree

__all__ = ["SearchResult", "solve"]


@dataclass
class SearchResult:
    """The explored tree and the chosen node chain (root first).

    ``exact``: the chain ends in the goal region (otherwise it ends at the node
    nearest the region). ``first_*``: the first solution, before shortening and
    optimising (pushes -1 when there was none); times are seconds from the start
    of :func:`solve`.
    """

    tree: Tree
    solution: list[int]
    exact: bool
    attempts: int
    first_pushes: int
    first_time_s: float
    first_cost: float
    shortened_pushes: int


def solve(problem: SearchProblem, rng: np.random.Generator, stop, reach=None,
          pushes_to_go: PushesToGo | None = None) -> SearchResult:
    """Search with the problem's options until ``stop()``.

    The Kayser RRT runs until its first solution; with ``shortcut`` the greedy
    shortening runs within half the search's extension attempts (at least 50);
    with ``optimize`` the optimiser runs until ``stop()`` or until it has
    tried ``optimize_iterations`` extensions, using ``reach`` (translation m, rotation rad: the most one push
    achieves) and the ``pushes_to_go`` lower bound.
    """
    t0 = time.perf_counter()
    o = problem.options
    tree = Tree(problem.start, problem.incoming_control, problem.incoming_end)
    extender = Extender(problem, rng, stop)
    found = grow(problem, tree, extender, rng, stop)
    first_time = time.perf_counter() - t0
    first = tree.depth(found) if found >= 0 else -1
    first_cost = float(tree.costs[found]) if found >= 0 else float("nan")
    if found > 0 and o.shortcut:
        found = shorten(problem, tree, extender, found, stop, max(50, extender.attempts // 2))
    shortened = tree.depth(found) if found >= 0 else -1
    if found > 0 and o.optimize:
        if reach is None or pushes_to_go is None:
            raise ValueError("optimize needs reach and pushes_to_go")
        a0, cap = extender.attempts, o.optimize_iterations

        def halt():
            return stop() or (cap is not None and extender.attempts - a0 >= cap)

        extender.stop = halt
        found = optimize(problem, tree, extender, rng, found, halt, reach, pushes_to_go)
    exact = found >= 0
    if not exact:
        found = int(np.argmin(problem.goal.distance(tree.states[:tree.n], o.orientation_weight)))
    return SearchResult(tree, tree.chain(found), exact, extender.attempts, first, first_time, first_cost, shortened)
