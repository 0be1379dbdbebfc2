"""The search tree: poses, parents, pushes and costs in growing NumPy arrays (world frame, m, rad)."""

from __future__ import annotations

import numpy as np

from .. import se2

__all__ = ["Tree"]


class Tree:
    """A tree of object poses; node 0 is the root (the start).

    Per node: ``states`` (3,) pose; ``parents`` (-1 for the root); ``controls`` (3,)
    the push (s, beta, d) from the parent (the root's is the previous executed push,
    or NaN s); ``costs`` cost-to-come; ``ends`` (2,) where the incoming push's stroke
    ended (world; NaN when unknown); ``active``: False for nodes an optimiser pruned
    (they stay in the arrays, so indices never move). Only the first ``n`` rows count.
    """

    def __init__(self, root, control=(np.nan, 0.0, 0.0), end=(np.nan, np.nan), capacity: int = 256):
        self.states = np.zeros((capacity, 3))
        self.parents = np.zeros(capacity, dtype=int)
        self.controls = np.zeros((capacity, 3))
        self.costs = np.zeros(capacity)
        self.ends = np.zeros((capacity, 2))
        self.active = np.zeros(capacity, dtype=bool)
        self.n = 0
        self.add(root, -1, control, 0.0, end)

    def __len__(self) -> int:
        return self.n

    def _grow(self, cap: int):
        if cap > len(self.states):
            new = max(cap, 2 * len(self.states))
            for name in ("states", "parents", "controls", "costs", "ends", "active"):
                a = getattr(self, name)
                b = np.zeros((new, *a.shape[1:]), dtype=a.dtype)
                b[:len(a)] = a
                setattr(self, name, b)

    def add(self, pose, parent: int, control, cost: float, end) -> int:
        """Append a node; returns its index."""
        self._grow(self.n + 1)
        i = self.n
        self.states[i], self.parents[i], self.controls[i] = pose, parent, control
        self.costs[i], self.ends[i], self.active[i] = cost, end, True
        self.n += 1
        return i

    def chain(self, node: int) -> list[int]:
        """Node indices from the root to ``node``."""
        out = []
        while node >= 0:
            out.append(int(node))
            node = int(self.parents[node])
        return out[::-1]

    def depth(self, node: int) -> int:
        """Number of pushes from the root to ``node``."""
        return len(self.chain(node)) - 1

    def distances(self, target, orientation_weight: float) -> np.ndarray:
        """SE(2) distance (n,) of every node to ``target`` (3,): position + weight * |angle|."""
        t = self.states[:self.n]
        return np.hypot(t[:, 0] - target[0], t[:, 1] - target[1]) \
            + orientation_weight * np.abs(se2.angle_difference(t[:, 2], target[2]))

    def nearest(self, target, orientation_weight: float, active_only: bool = False) -> int:
        """The node nearest ``target`` (the nearest active one with ``active_only``)."""
        d = self.distances(target, orientation_weight)
        if active_only:
            d = np.where(self.active[:self.n], d, np.inf)
        return int(np.argmin(d))

    def best_near(self, target, radius: float, orientation_weight: float) -> int:
        """SST's best-first selection: the cheapest active node within ``radius`` of ``target``,
        or the nearest active node when none is that close."""
        d = self.distances(target, orientation_weight)
        act = self.active[:self.n]
        near = act & (d <= radius)
        if near.any():
            return int(np.argmin(np.where(near, self.costs[:self.n], np.inf)))
        return int(np.argmin(np.where(act, d, np.inf)))
