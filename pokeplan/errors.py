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


class InvalidArgument(PokeplanError, ValueError):
    """An argument of the right type with a value the library cannot use (a negative seed,
    a NaN tolerance, a size past its bound). The message names the argument as Python calls it."""


class InvalidArgumentType(PokeplanError, TypeError):
    """An argument of the wrong type (a pose given as a string, a float sample count)."""


class OutputIsInput(InvalidArgument):
    """An output path that is one of the command's inputs, or an existing dataset that a
    non-dataset writer would replace."""
