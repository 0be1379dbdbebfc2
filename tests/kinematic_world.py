"""A second world that is not PyBullet: a deterministic kinematic pushing model, for the tests.

The object's centre moves ``GAIN`` times the pusher's travel along the push direction, and
the object turns by the push's moment about its centre: ``dtheta = TURN * (r x u) * d / R^2``
(r: centre to contact, u: push direction, d: travel past the contact, R: the footprint's
radius). It is quasi-static and frictionless in every other sense: a real, different world,
simple enough to reason about. Leaving the table raises ObjectLost.

Factories (``tests/kinematic_world.py:NAME`` on the command line):
    make_world   a simulator: reset puts the object anywhere
    make_robot   a "robot": one instance only, reset raises ResetUnavailable
    make_losing_tracker  a simulator whose tracker loses the object after two pushes
                 (observe returns NaN from then on)
"""

from __future__ import annotations

import math

import numpy as np

from pokeplan.worlds import ObjectLost, ResetUnavailable

GAIN = 0.8
TURN = 0.6
TABLE = (-0.5, 0.5, -0.4, 0.4)


class KinematicWorld:
    """The World protocol over the kinematic model above (world frame, meters, radians)."""

    pusher_radius = 0.01
    clearance = 0.005

    def __init__(self, spec, can_reset: bool = True, table=TABLE):
        self.spec = spec
        self.pose = np.zeros(3)
        self.can_reset = can_reset
        self.table = table
        self.pushes = 0
        self.closed = False

    def observe(self) -> np.ndarray:
        return self.pose.copy()

    def execute(self, push) -> None:
        u = np.asarray(push.direction_world, float)
        d = float(np.dot(np.asarray(push.end_world) - np.asarray(push.start_world), u))  # travel past contact
        r = np.asarray(push.contact_world, float) - self.pose[:2]
        moment = r[0] * u[1] - r[1] * u[0]
        radius = self.spec.contour.radius
        x, y = self.pose[:2] + GAIN * d * u
        theta = math.remainder(self.pose[2] + TURN * moment * d / radius ** 2, 2 * math.pi)
        self.pose = np.array([x, y, theta])
        self.pushes += 1
        x0, x1, y0, y1 = self.table
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise ObjectLost(f"the object left the table at ({x:+.3f}, {y:+.3f})")

    def reset(self, pose) -> None:
        if not self.can_reset:
            raise ResetUnavailable("this robot cannot put the object back; a person must")
        self.pose = np.asarray(pose, float).copy()

    def close(self) -> None:
        self.closed = True


def make_world(spec, scene=None, seed=0, gui=False):
    return KinematicWorld(spec)


def make_robot(spec, scene=None, seed=0, gui=False):
    """A 'robot' on a small table: it cannot reset, and a few pushes carry the object off it."""
    return KinematicWorld(spec, can_reset=False, table=(-0.05, 0.05, -0.05, 0.05))


make_robot.single_instance = True


class _LosingTracker(KinematicWorld):
    def observe(self) -> np.ndarray:
        return np.full(3, np.nan) if self.pushes >= 2 else self.pose.copy()


def make_losing_tracker(spec, scene=None, seed=0, gui=False):
    return _LosingTracker(spec)
