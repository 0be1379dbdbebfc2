"""The world interface: what exploration, execution and the benchmark need of a simulator or a robot.

A world holds one object on a table (world frame: x-y on the table, meters and
radians) and does four things::

    observe() -> (3,) array     the pose (x, y, theta) of the object's geometric centre
    execute(push) -> None       perform one pokeplan.objects.Push given in the world frame
                                (prepush_world -> start_world -> end_world along
                                direction_world); raise ObjectLost when the object
                                tipped over or left the table
    reset(pose) -> None         put the object flat at pose; a world that cannot (a
                                robot) raises ResetUnavailable
    close() -> None

Everything else (the poses before and after a push, the displacement in the
object frame, "no contact" when the object did not move) the library computes
from ``observe()``. A world may offer more (PyBullet's world returns a rich
:class:`~pokeplan.worlds.pybullet.PushResult` from ``execute`` and can
``render``), and code that finds such extras uses them. One such extra has a
protocol here: :class:`ControlledPushing`, a pusher under closed-loop velocity
control whose object path is recorded (the Hermans et al. baseline's trials).

Worlds are made by a *factory*: ``factory(spec, scene, seed, gui) -> World``.
Exploration calls it once per worker process, so a factory must be importable
there: give it as ``"package.module:function"`` or ``"path/to/file.py:function"``
(:func:`load_factory`), or as a top-level function. A factory with the
attribute ``single_instance = True`` is one physical robot: exploration refuses
more than one worker for it.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import InvalidArgument, InvalidArgumentType, PokeplanError

__all__ = ["World", "WorldFactory", "ObjectLost", "ResetUnavailable", "make_world", "load_factory",
           "factory_name", "is_single_instance", "check_world", "ControlledPushing", "ControlledPushResult",
           "PushController"]


class ObjectLost(PokeplanError):
    """The object tipped over or left the table during a push."""

    exit_code = 4


class ResetUnavailable(PokeplanError):
    """The world cannot put the object back by itself (a real robot): a person must."""


@runtime_checkable
class World(Protocol):
    """A simulator or a robot with one object on a table (see the module docstring)."""

    def observe(self) -> np.ndarray: ...

    def execute(self, push) -> None: ...

    def reset(self, pose) -> None: ...

    def close(self) -> None: ...


# A closed-loop pusher controller: (object pose (3,), pusher centre (2,), t s since the start) -> world-frame
# pusher velocity (2,) in m/s. It may keep state between calls (an estimate of the object's turn rate).
PushController = Callable[[np.ndarray, np.ndarray, float], np.ndarray]


@dataclass(frozen=True)
class ControlledPushResult:
    """One push under closed-loop velocity control (:meth:`ControlledPushing.push_controlled`).

    Attributes (world frame, meters, radians, seconds):
        times: (T,) time of each control step from the start of the push; ``times[0] == 0``.
        object_path: (T, 3) the observed object pose (geometric centre) at each control step,
            ``object_path[0]`` before the first command.
        pusher_path: (T, 2) the observed pusher centre at the same instants.
        commands: (T - 1, 2) the velocity the controller returned at each step but the last (m/s).
        pose_before, pose_after: (3,) before the push and after the pusher left and the object settled.
        contact_steps: physics steps with pusher-object contact.
        tipped, off_table: the object tipped over or left the table (the push stops early then).
        settle_steps: physics steps spent waiting for the object to stop afterwards.
    """

    times: np.ndarray
    object_path: np.ndarray
    pusher_path: np.ndarray
    commands: np.ndarray
    pose_before: np.ndarray
    pose_after: np.ndarray
    contact_steps: int
    tipped: bool
    off_table: bool
    settle_steps: int = 0

    @property
    def no_contact(self) -> bool:
        """The pusher never touched the object."""
        return self.contact_steps == 0

    @property
    def duration_s(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    def to_dict(self) -> dict:
        return {"times": self.times.tolist(), "object_path": self.object_path.tolist(),
                "pusher_path": self.pusher_path.tolist(), "commands": self.commands.tolist(),
                "pose_before": self.pose_before.tolist(), "pose_after": self.pose_after.tolist(),
                "contact_steps": self.contact_steps, "tipped": self.tipped, "off_table": self.off_table,
                "settle_steps": self.settle_steps}


@runtime_checkable
class ControlledPushing(Protocol):
    """An optional extra of a world: a pusher under velocity control in closed loop.

    ``push_controlled(start_world (2,), controller, duration_s, dt) -> ControlledPushResult``
    places the pusher at ``start_world`` (clear of the object), then every ``dt`` seconds calls
    ``controller(pose, pusher, t)`` with the observed object pose and pusher centre and moves
    the pusher at the returned world-frame velocity until ``duration_s`` has passed; it records
    the object's and the pusher's paths. Callers check ``isinstance(world, ControlledPushing)``.
    The PyBullet :class:`~pokeplan.worlds.pybullet.PushWorld` has it.
    """

    def push_controlled(self, start_world, controller: PushController, duration_s: float,
                        dt: float = ...) -> ControlledPushResult: ...


WorldFactory = Callable[..., World]  # (spec: ObjectSpec, scene: Scene | None, seed: int, gui: bool) -> World


def make_world(spec, scene=None, seed: int = 0, gui: bool = False) -> World:
    """The default factory: a PyBullet :class:`~pokeplan.worlds.pybullet.PushWorld` with the
    scene's obstacles (``seed`` is unused: PyBullet in DIRECT mode is deterministic)."""
    from .pybullet import PushWorld

    world = PushWorld(spec, gui=gui)
    if scene is not None:
        world.add_scene(scene)
    return world


def check_world(world, where: str = "the world factory") -> World:
    """Raise InvalidArgumentType unless ``world`` has observe, execute, reset and close."""
    missing = [m for m in ("observe", "execute", "reset", "close") if not callable(getattr(world, m, None))]
    if missing:
        raise InvalidArgumentType(f"{where} returned {type(world).__name__}, which has no "
                                  f"{', '.join(missing)}: a world needs observe, execute, reset and close")
    return world


def load_factory(ref) -> WorldFactory:
    """A world factory from ``None`` (PyBullet), a callable, ``"module:function"`` or
    ``"path/to/file.py:function"``; a reference that does not resolve is a one-line error."""
    if ref is None:
        return make_world
    if callable(ref):
        return ref
    if not isinstance(ref, str) or ":" not in ref:
        raise InvalidArgument(f"world must be MODULE:FUNCTION or FILE.py:FUNCTION, got {ref!r:.60}")
    target, _, attr = ref.rpartition(":")
    if not target or not attr.isidentifier():
        raise InvalidArgument(f"world must be MODULE:FUNCTION or FILE.py:FUNCTION, got {ref!r:.60}")
    try:
        if target.endswith(".py") or "/" in target:
            path = Path(target)
            if not path.is_file():
                raise InvalidArgument(f"world: {target} does not exist")
            name = f"pokeplan_world_{abs(hash(str(path.resolve())))}"
            module = sys.modules.get(name)
            if module is None:
                spec = importlib.util.spec_from_file_location(name, path)
                module = importlib.util.module_from_spec(spec)
                sys.modules[name] = module
                spec.loader.exec_module(module)
        else:
            module = importlib.import_module(target)
    except PokeplanError:
        raise
    except Exception as exc:  # the user's module failed to import: say which and why, in one line  # noqa: BLE001
        sys.modules.pop(locals().get("name", ""), None)
        raise InvalidArgument(f"world: cannot import {target} ({type(exc).__name__}: {str(exc)[:100]})") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise InvalidArgument(f"world: {target} has no function {attr}")
    return factory


def factory_name(factory) -> str:
    """A readable name of a factory, for results tables."""
    if factory is None or factory is make_world:
        return "pybullet"
    if isinstance(factory, str):
        return factory
    return f"{getattr(factory, '__module__', '?')}:{getattr(factory, '__qualname__', repr(factory))}"


def is_single_instance(factory) -> bool:
    """True for a factory that stands for one physical robot (``single_instance = True``)."""
    return bool(getattr(load_factory(factory), "single_instance", False))
