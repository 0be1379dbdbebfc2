"""The exceptions pokeplan raises for bad input and stopped work.

Every error a user can cause is a :class:`PokeplanError`; the CLI prints its
message on one line and exits non-zero. Anything else is a bug.
"""


class PokeplanError(Exception):
    """Base class: a problem with the user's input or environment."""

    exit_code = 2


class ObjectSpecError(PokeplanError):
    """An object spec that cannot be used (unknown name, bad TOML, bad shape)."""


class DatasetError(PokeplanError):
    """A dataset file that cannot be read, written or appended to."""


class ExplorationStopped(PokeplanError):
    """Exploration stopped early (the object passed the emergency radius)."""

    exit_code = 3


class MissingDependency(PokeplanError):
    """An optional package needed for this feature is not installed."""
