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
``render``), and code that finds such extras uses them.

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
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import InvalidArgument, InvalidArgumentType, PokeplanError

__all__ = ["World", "WorldFactory", "ObjectLost", "ResetUnavailable", "make_world", "load_factory",
           "factory_name", "is_single_instance", "check_world"]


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
