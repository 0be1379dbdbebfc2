"""Realism knobs: seeded wrappers around any world, and physical randomisation of PyBullet's.

- :class:`ObservationNoise`: ``observe()`` adds Gaussian noise (σx, σy, σθ) to the pose.
- :class:`ExecutionNoise`: each push's stroke is shifted sideways by N(0, σ_lateral) m,
  turned about its start by N(0, σ_direction) rad, and its travel scaled by
  N(1, σ_scale) (at least 0.1).
- :func:`randomized_pybullet`: a factory whose PyBullet world draws per world (per trial):
  the table friction and the pusher friction scaled by U(lo, hi), the mass scaled by
  U(lo, hi), the centre of mass moved to a uniform point within ``com`` m of the centre
  and inside the footprint (shrunk by 2 mm).

Wrappers compose (``ExecutionNoise(ObservationNoise(world))``) and keep the World
protocol; :class:`Realism` describes a set of knobs, builds the factory for them and
states them in one line for results tables. The same seed gives the same noise.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .. import se2
from ..errors import InvalidArgument
from ..validate import number
from .base import check_world, load_factory

__all__ = ["ObservationNoise", "ExecutionNoise", "randomized_pybullet", "Realism", "parse_realism"]


class _Wrapper:
    """Passes the World protocol (and any extra attribute) through to the wrapped world."""

    def __init__(self, world):
        self.world = check_world(world, "the wrapped world")

    def observe(self):
        return self.world.observe()

    def execute(self, push):
        return self.world.execute(push)

    def reset(self, pose) -> None:
        self.world.reset(pose)

    def close(self) -> None:
        self.world.close()

    def __getattr__(self, name):  # render, pusher_radius, last_result, ...
        return getattr(self.world, name)


class ObservationNoise(_Wrapper):
    """``observe()`` returns the pose plus N(0, sigma) noise, sigma = (σx, σy, σθ) in m, m, rad."""

    def __init__(self, world, sigma, seed: int = 0):
        super().__init__(world)
        self.sigma = np.array([number(v, "sigma", 0.0, 1.0) for v in sigma], float)
        if self.sigma.shape != (3,):
            raise InvalidArgument(f"sigma must be (sx, sy, stheta), got {sigma!r:.40}")
        self.rng = np.random.default_rng([int(seed), 101])

    def observe(self):
        pose = np.asarray(self.world.observe(), float) + self.rng.normal(0.0, 1.0, 3) * self.sigma
        pose[2] = math.remainder(pose[2], 2 * math.pi)
        return pose


class ExecutionNoise(_Wrapper):
    """Each push's stroke: a lateral offset N(0, lateral) m, a direction error N(0, direction)
    rad about its start, and its travel scaled by N(1, scale)."""

    def __init__(self, world, lateral: float = 0.0, direction: float = 0.0, scale: float = 0.0, seed: int = 0):
        super().__init__(world)
        self.lateral = number(lateral, "lateral", 0.0, 0.1, unit="m")
        self.direction = number(direction, "direction", 0.0, 1.0, unit="rad")
        self.scale = number(scale, "scale", 0.0, 1.0)
        self.rng = np.random.default_rng([int(seed), 202])
        self.last_error = np.zeros(3)  # (lateral m, direction rad, scale) of the last push

    def perturb(self, push):
        """The push as the noisy arm would perform it."""
        lat, ang, sc = self.rng.normal(0.0, 1.0, 3) * (self.lateral, self.direction, self.scale)
        sc = max(0.1, 1.0 + sc)
        self.last_error = np.array([lat, ang, sc])
        u = np.asarray(push.direction_world, float)
        normal = np.array([-u[1], u[0]])
        start = np.asarray(push.start_world, float) + lat * normal
        u2 = se2.rotate(u, ang)
        pre = start - u2 * float(np.linalg.norm(np.asarray(push.start_world) - np.asarray(push.prepush_world)))
        travel = float(np.linalg.norm(np.asarray(push.end_world) - np.asarray(push.start_world))) * sc
        return dataclasses.replace(push, direction_world=u2, start_world=start, end_world=start + travel * u2,
                                   prepush_world=pre, contact_world=np.asarray(push.contact_world) + lat * normal)

    def execute(self, push):
        return self.world.execute(self.perturb(push))


def _draw_com(rng, spec, radius: float):
    """A uniform point within ``radius`` of the centre and 2 mm inside the footprint."""
    for _ in range(1000):
        r, a = radius * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
        p = np.array([r * math.cos(a), r * math.sin(a)])
        if spec.contour.contains(p[None], margin=0.002)[0]:
            return (float(p[0]), float(p[1]))
    return (0.0, 0.0)


def randomized_pybullet(friction=(1.0, 1.0), mass=(1.0, 1.0), com: float = 0.0, config=None):
    """A PyBullet world factory that randomises each world it makes (seeded by the factory's seed)."""
    from .pybullet import PushWorld, WorldConfig

    base = config or WorldConfig()

    def factory(spec, scene=None, seed=0, gui=False):
        rng = np.random.default_rng([int(seed), 303])
        f = rng.uniform(*friction)
        m = rng.uniform(*mass)
        c = _draw_com(rng, spec, com) if com > 0 else spec.com_offset
        varied = dataclasses.replace(spec, friction=spec.friction * f, mass=spec.mass * m, com_offset=c)
        world = PushWorld(varied, dataclasses.replace(base, pusher_friction=base.pusher_friction * f), gui=gui)
        if scene is not None:
            world.add_scene(scene)
        world.randomization = {"friction_scale": float(f), "mass_scale": float(m), "com_offset": list(c)}
        return world

    return factory


@dataclass(frozen=True)
class Realism:
    """A set of realism knobs (all off by default). obs: (σx, σy, σθ); exec: (lateral m, direction
    rad, scale); friction, mass: (lo, hi) scales; com: radius (m) of the centre-of-mass draw."""

    obs: tuple[float, float, float] = (0.0, 0.0, 0.0)
    exec: tuple[float, float, float] = (0.0, 0.0, 0.0)
    friction: tuple[float, float] = (1.0, 1.0)
    mass: tuple[float, float] = (1.0, 1.0)
    com: float = 0.0

    def __post_init__(self):
        for lo, hi, key in ((self.friction[0], self.friction[1], "friction"), (self.mass[0], self.mass[1], "mass")):
            if not (0.0 < number(lo, key, 0.0, 10.0) <= number(hi, key, 0.0, 10.0)):
                raise InvalidArgument(f"{key} must be lo:hi with 0 < lo <= hi, got {lo}:{hi}")
        number(self.com, "com", 0.0, 0.5, unit="m")

    @property
    def active(self) -> bool:
        return self != Realism()

    def describe(self) -> str:
        """One line for a results table."""
        if not self.active:
            return "no noise, no randomisation"
        parts = []
        if any(self.obs):
            parts.append(f"observation noise σ = {self.obs[0] * 1000:g} mm, {self.obs[1] * 1000:g} mm, "
                         f"{self.obs[2]:g} rad")
        if any(self.exec):
            parts.append(f"execution noise σ = {self.exec[0] * 1000:g} mm lateral, {self.exec[1]:g} rad, "
                         f"{self.exec[2]:g} distance scale")
        if self.friction != (1.0, 1.0):
            parts.append(f"friction × U({self.friction[0]:g}, {self.friction[1]:g})")
        if self.mass != (1.0, 1.0):
            parts.append(f"mass × U({self.mass[0]:g}, {self.mass[1]:g})")
        if self.com > 0:
            parts.append(f"centre of mass within {self.com * 1000:g} mm")
        return "; ".join(parts)

    def factory(self, world=None):
        """The world factory with these knobs: randomisation needs the PyBullet world (``world`` None);
        noise wraps any world."""
        randomizes = self.friction != (1.0, 1.0) or self.mass != (1.0, 1.0) or self.com > 0
        if randomizes and world is not None:
            raise InvalidArgument("physical randomisation (friction, mass, com) needs the PyBullet world")
        inner = randomized_pybullet(self.friction, self.mass, self.com) if randomizes else load_factory(world)
        if not (any(self.obs) or any(self.exec)):
            return inner
        obs, exe = self.obs, self.exec

        def factory(spec, scene=None, seed=0, gui=False):
            w = inner(spec, scene, seed, gui)
            if any(exe):
                w = ExecutionNoise(w, *exe, seed=seed)
            if any(obs):
                w = ObservationNoise(w, obs, seed=seed)
            return w

        factory.single_instance = getattr(inner, "single_instance", False)
        return factory


def parse_realism(noise=(), randomize: str | None = None) -> Realism:
    """``--noise obs=SX,ST`` / ``obs=SX,SY,ST`` / ``exec=LAT,DIR[,SCALE]`` (repeatable) and
    ``--randomize friction=LO:HI,mass=LO:HI,com=R`` as a :class:`Realism`."""
    kw: dict = {}
    for item in noise or ():
        key, _, vals = str(item).partition("=")
        try:
            v = [float(x) for x in vals.split(",") if x.strip()]
        except ValueError:
            raise InvalidArgument(f"noise: {item!r} needs numbers, e.g. obs=0.002,0.02 or exec=0.003,0.05") from None
        if key == "obs" and len(v) in (2, 3):
            kw["obs"] = (v[0], v[0], v[1]) if len(v) == 2 else tuple(v)
        elif key == "exec" and len(v) in (2, 3):
            kw["exec"] = (v[0], v[1], v[2] if len(v) == 3 else 0.0)
        else:
            raise InvalidArgument(f"noise: {item!r} is not obs=SXY,STHETA, obs=SX,SY,STHETA or exec=LAT,DIR[,SCALE]")
    for part in (randomize or "").split(","):
        if not part.strip():
            continue
        key, _, val = part.partition("=")
        try:
            if key in ("friction", "mass"):
                lo, _, hi = val.partition(":")
                kw[key] = (float(lo), float(hi or lo))
            elif key == "com":
                kw["com"] = float(val)
            else:
                raise ValueError
        except ValueError:
            raise InvalidArgument(f"randomize: {part!r} is not friction=LO:HI, mass=LO:HI or com=R") from None
    return Realism(**kw)
