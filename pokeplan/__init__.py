"""pokeplan: plan and execute pushes that move an object on a table to a goal pose.

The public API, importable from the top level (loaded on first use, so
``import pokeplan`` stays light: PyBullet, torch, OMPL and matplotlib load
only in the modules that need them)::

    import pokeplan
    spec = pokeplan.load_object("box_uniform")
    with pokeplan.PushWorld(spec) as world:
        result = world.push([0.15, 0.0, 0.05])      # (s, beta, d) in the object frame
    from pokeplan.explore import explore            # a module and its function share the name
    summary = explore(spec, 3000, "data/box_uniform.sqlite", seed=0, workers=2)
    with pokeplan.Dataset.open("data/box_uniform.sqlite") as ds:
        arrays = ds.arrays()                        # features (N, 5), displacement (N, 3), ...
"""

from importlib import import_module

__version__ = "0.1.0"

_EXPORTS = {
    "se2": ("pokeplan.se2", None),
    "load_object": ("pokeplan.objects", "load_object"),
    "builtin_object_names": ("pokeplan.objects", "builtin_object_names"),
    "ObjectSpec": ("pokeplan.objects", "ObjectSpec"),
    "PushBounds": ("pokeplan.objects", "PushBounds"),
    "PushWorld": ("pokeplan.worlds", "PushWorld"),
    "WorldConfig": ("pokeplan.worlds", "WorldConfig"),
    "PushResult": ("pokeplan.worlds", "PushResult"),
    "ExploreConfig": ("pokeplan.explore", "ExploreConfig"),
    "SafeZone": ("pokeplan.explore", "SafeZone"),
    "Dataset": ("pokeplan.dataset", "Dataset"),
    "PokeplanError": ("pokeplan.errors", "PokeplanError"),
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name):
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'pokeplan' has no attribute {name!r}") from None
    mod = import_module(module)
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value
    return value
