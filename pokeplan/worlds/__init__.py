"""Worlds: the interface every simulator or robot implements, and the PyBullet world.

:mod:`pokeplan.worlds.base` defines the :class:`World` protocol (observe,
execute, reset, close), the factory convention and :class:`ObjectLost`;
:mod:`pokeplan.worlds.pybullet` is the default world. Exploration, execution
and the benchmark depend only on the interface.
"""

from .base import (ObjectLost, ResetUnavailable, World, WorldFactory, check_world, factory_name, is_single_instance,
                   load_factory, make_world)
from .pybullet import PushResult, PushWorld, WorldConfig, require_display

__all__ = ["World", "WorldFactory", "ObjectLost", "ResetUnavailable", "make_world", "load_factory", "factory_name",
           "is_single_instance", "check_world", "PushWorld", "WorldConfig", "PushResult", "require_display"]
