"""Growing the tree: k random candidate pushes from a node, scored in one batched model call.

Of the candidates whose predicted end pose is valid, the ``max_push_checks`` best
(by the score) get the full push check (object swept between the poses, pusher
stroke); the first that passes becomes a child. The score is the predicted SE(2)
distance to the target (or a :class:`~pokeplan.search.problem.Scorer`'s rank),
plus ``contact_weight`` per meter of contact change along the perimeter from the
node's incoming push, plus the model's risk penalty.
"""

from __future__ import annotations

import numpy as np

from .. import se2
from .cost import edge_cost, edge_costs
from .problem import SearchProblem, scores_of
from .tree import Tree

__all__ = ["Extender"]

_S_MAX = np.nextafter(1.0, 0.0)


class Extender:
    """Extends a :class:`Tree` for one :class:`SearchProblem`; draws from ``rng``.

    ``stop()`` (optional) is checked inside an extension, so a long candidate check
    ends near the time limit; an interrupted extension returns -1. ``attempts``
    counts the extensions tried (a node's batch of :meth:`children` counts as one).
    """

    def __init__(self, problem: SearchProblem, rng: np.random.Generator, stop=None):
        self.problem, self.rng, self.stop = problem, rng, stop
        self.attempts = 0

    def candidates(self, n: int | None = None) -> np.ndarray:
        """(n, 3) uniform random pushes within the bounds (default n = k); the contacts s from the
        options' ``contact_prior`` when there is one."""
        o = self.problem.options
        low, high = o.bounds.low, o.bounds.high
        cand = low + (high - low) * self.rng.random((o.k if n is None else n, 3))
        if o.contact_prior is not None:
            cand[:, 0] = o.contact_prior.sample(self.rng, len(cand))
        cand[:, 0] = np.minimum(cand[:, 0], _S_MAX)
        return cand

    def extend(self, tree: Tree, node: int, target, max_cost: float = np.inf) -> int:
        """Add the best valid candidate push from ``node`` towards ``target`` (3,); returns the new
        node or -1. ``max_cost``: skip candidates whose cost-to-come would reach it."""
        self.attempts += 1
        pr = self.problem
        o = pr.options
        pose = tree.states[node]
        cand = self.candidates()
        if pr.uses_risk:
            nxt, penalty = pr.successors_with_risk(pose, cand)
        else:
            nxt, penalty = pr.successors(pose, cand), 0.0
        if o.scorer is not None:
            score = scores_of(o.scorer, pose, target, cand) + penalty
        else:
            score = se2.distance(nxt, target, o.orientation_weight) + penalty
        if o.contact_weight > 0:
            score = score + o.contact_weight * pr.contact_change(tree.controls[node, 0], cand[:, 0])
        ok = pr.checker.poses_valid(nxt, stop=self.stop)  # cheap filter first: the end poses
        if ok is None:  # the time limit passed during the check
            return -1
        order = [i for i in np.argsort(score, kind="stable") if ok[i]][:o.max_push_checks]
        if not order:
            return -1
        st = pr.stroke(pose, cand[order])
        bounded = max_cost < np.inf
        if bounded:  # the optimiser's bound: skip what would cost too much before checking it
            costs = tree.costs[node] + edge_costs(pr, tree.ends[node], st.prepush, nxt[order])
        leaving = node == 0 and pr.start_touching
        for j, i in enumerate(order):
            if j % 8 == 7 and self.stop is not None and self.stop():
                return -1
            if bounded and costs[j] >= max_cost:
                continue
            if pr.push_free(pose, nxt[i], st.prepush[j], st.end[j], leaving):
                cost = costs[j] if bounded else tree.costs[node] + edge_cost(pr, tree.ends[node], st.prepush[j],
                                                                              nxt[i])
                return tree.add(nxt[i], node, cand[i], cost, st.end[j])
        return -1

    def long_candidates(self, n: int) -> np.ndarray:
        """(n, 3) pushes: half uniform within the bounds, half with ``d`` in the top quarter of its
        range (a plan with few pushes is made of long ones; the uniform half keeps the short
        pushes a precise approach needs)."""
        cand = self.candidates(n)
        low, high = self.problem.options.bounds.low[2], self.problem.options.bounds.high[2]
        half = n // 2
        cand[:half, 2] = high - 0.25 * (high - low) * self.rng.random(half)
        return cand

    def children(self, tree: Tree, nodes, n: int, long: bool = False):
        """``n`` random pushes from each of ``nodes`` (M,), predicted in one model call: parent
        nodes (M n,), controls (M n, 3), predicted poses (M n, 3), whether each end pose is valid
        (M n,) (None when ``stop()`` interrupted the check) and the contact change (M n,) m from
        the parent's incoming push. Nothing is added to the tree."""
        pr = self.problem
        self.attempts += len(nodes)
        nodes = np.repeat(np.asarray(nodes, dtype=int), n)
        cand = self.long_candidates(len(nodes)) if long else self.candidates(len(nodes))
        disp = pr.model.predict(pr.spec.features(cand))  # object frame: the same at every pose
        nxt = se2.compose(tree.states[nodes], disp)
        ok = pr.checker.poses_valid(nxt, stop=self.stop)
        return nodes, cand, nxt, ok, pr.contact_change(tree.controls[nodes, 0], cand[:, 0])

    def add_checked(self, tree: Tree, node: int, control, next_pose) -> int:
        """Add the push ``control`` from ``node`` ending at ``next_pose`` (its end pose already found
        valid) if its full push check passes; returns the new node or -1."""
        pr = self.problem
        pose = tree.states[node]
        st = pr.stroke(pose, np.asarray(control, float)[None])
        if not pr.push_free(pose, next_pose, st.prepush[0], st.end[0], node == 0 and pr.start_touching):
            return -1
        cost = tree.costs[node] + edge_costs(pr, tree.ends[node], st.prepush, np.asarray(next_pose)[None])[0]
        return tree.add(next_pose, node, control, cost, st.end[0])

    def replay(self, tree: Tree, node: int, controls) -> int:
        """Apply fixed pushes ``controls`` (K, 3) from ``node``, checking each; returns the last new
        node, or -1 as soon as one is invalid (the nodes added so far stay in the tree)."""
        pr = self.problem
        for u in np.asarray(controls, float).reshape(-1, 3):
            if self.stop is not None and self.stop():
                return -1
            pose = tree.states[node].copy()
            nxt = pr.successors(pose, u[None])
            st = pr.stroke(pose, u[None])
            if not (pr.checker.pose_valid(nxt[0])
                    and pr.push_free(pose, nxt[0], st.prepush[0], st.end[0], node == 0 and pr.start_touching)):
                return -1
            cost = tree.costs[node] + edge_costs(pr, tree.ends[node], st.prepush, nxt)[0]
            node = tree.add(nxt[0], node, u, cost, st.end[0])
        return node
