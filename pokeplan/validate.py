"""Argument checks shared by the library and the CLI.

Each check takes the value and the argument's name as Python calls it
(``seed``, ``time_limit``, ``goal``) and returns the value in its canonical
type, or raises :class:`~pokeplan.errors.InvalidArgumentType` (a ``TypeError``)
for the wrong type and :class:`~pokeplan.errors.InvalidArgument` (a
``ValueError``) for a value out of range. The CLI shows the same messages.

Bounds on sizes (``MAX_*``) keep one call's memory and time in reason: a value
past them is a typing mistake far more often than a wish.
"""

from __future__ import annotations

import math
import numbers
import tomllib
from pathlib import Path

import numpy as np

from .errors import InvalidArgument, InvalidArgumentType, PokeplanError

__all__ = ["integer", "seed", "point", "push_features", "number", "pose", "read_text", "parse_toml", "MAX_SEED", "MAX_POSE_ANGLE"]

MAX_SEED = 2**63 - 1
MAX_POSE_ANGLE = 1000.0  # rad: a pose angle beyond this is a unit mistake, not a turn
MAX_TOML_BYTES = 1 << 20  # object and scene files are a few hundred bytes


def integer(value, name: str, low: int | None = None, high: int | None = None) -> int:
    """An int (not a bool, not a float) within [low, high]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InvalidArgumentType(f"{name} must be an integer, got {type(value).__name__} {value!r:.40}")
    v = int(value)
    if low is not None and v < low:
        raise InvalidArgument(f"{name} must be at least {low}, got {v}")
    if high is not None and v > high:
        raise InvalidArgument(f"{name} must be at most {high}, got {v}")
    return v


def seed(value, name: str = "seed") -> int:
    """A random seed: an integer in [0, 2**63 - 1]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InvalidArgumentType(f"{name} must be a non-negative integer, got {type(value).__name__} "
                                  f"{value!r:.40}")
    if not 0 <= int(value) <= MAX_SEED:
        raise InvalidArgument(f"{name} must be a non-negative integer below 2**63, got {int(value)}")
    return int(value)


def number(value, name: str, low: float | None = None, high: float | None = None, *,
           low_open: bool = False, high_open: bool = False, allow_inf: bool = False, unit: str = "") -> float:
    """A real number (not a bool, not NaN; infinite only with ``allow_inf``) within the bounds."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidArgumentType(f"{name} must be a number, got {type(value).__name__} {value!r:.40}")
    v = float(value)
    u = f" {unit}" if unit else ""
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise InvalidArgument(f"{name} must be a finite number, got {v}")
    if low is not None and (v <= low if low_open else v < low):
        raise InvalidArgument(f"{name} must be {'>' if low_open else '>='} {low:g}{u}, got {v:g}")
    if high is not None and (v >= high if high_open else v > high):
        raise InvalidArgument(f"{name} must be {'<' if high_open else '<='} {high:g}{u}, got {v:g}")
    return v


def pose(value, name: str) -> np.ndarray:
    """A pose (x, y, theta): three finite numbers (m, m, rad); theta is wrapped to [-pi, pi].

    |theta| above ``MAX_POSE_ANGLE`` is refused: such an angle is a unit mistake.
    """
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") \
            or any(isinstance(v, (bool, np.bool_)) for v in value):
        raise InvalidArgumentType(f"{name} must be a pose (x, y, theta) of three numbers, got "
                                  f"{type(value).__name__} {value!r:.40}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise InvalidArgumentType(f"{name} must be a pose (x, y, theta) of three numbers") from None
    if arr.shape != (3,) or arr.dtype.kind not in "iuf":
        raise InvalidArgument(f"{name} must be a pose (x, y, theta) of three numbers, got {value!r:.60}")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        raise InvalidArgument(f"{name} must be finite, got {arr.tolist()}")
    if abs(arr[2]) > MAX_POSE_ANGLE:
        raise InvalidArgument(f"{name}: theta {arr[2]:g} rad is not a plausible angle (|theta| > "
                              f"{MAX_POSE_ANGLE:g} rad); give radians or NNdeg")
    arr[2] = math.remainder(arr[2], 2 * math.pi)
    return arr


def read_text(path, what: str, error: type[PokeplanError] = PokeplanError, max_bytes: int = MAX_TOML_BYTES) -> str:
    """The UTF-8 text of a small file, or ``error`` with one line saying why not."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise error(f"{what} {path} is {size} bytes; a {what} is at most {max_bytes} bytes")
        raw = path.read_bytes()
    except IsADirectoryError:
        raise error(f"{what} {path} is a directory") from None
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror}") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{what} {path} is not UTF-8 text (byte {exc.start})") from None


def parse_toml(text: str, where: str, error: type[PokeplanError] = PokeplanError) -> dict:
    """Parse TOML; malformed or absurdly nested text is ``error``, never a traceback."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{where}: malformed TOML: {exc}") from None
    except RecursionError:
        raise error(f"{where}: malformed TOML: nested too deeply") from None


def point(value, name: str = "com") -> np.ndarray:
    """A point (x, y in m) as a float (2,) array; InvalidArgument(Type) for anything else."""
    try:
        p = np.asarray(value, float).reshape(-1)
    except (TypeError, ValueError):
        raise InvalidArgumentType(f"{name} must be two numbers (x, y in m)") from None
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise InvalidArgument(f"{name} must be two finite numbers (x, y in m)")
    return p


def push_features(features) -> np.ndarray:
    """Push features as a float (N, 5) array; InvalidArgument(Type) for another shape or a NaN / inf
    (a silent NaN displacement would turn into a NaN pose downstream)."""
    if np.iscomplexobj(features):
        raise InvalidArgumentType("features must be real numbers, not complex")
    try:
        f = np.asarray(features, dtype=float)
    except (TypeError, ValueError):
        raise InvalidArgumentType("features must be an (N, 5) array of numbers") from None
    if f.ndim != 2 or f.shape[1] != 5:
        raise InvalidArgument(f"push features must have shape (N, 5), got {f.shape}")
    if not np.isfinite(f).all():
        row = int(np.flatnonzero(~np.isfinite(f).all(axis=1))[0])
        raise InvalidArgument(f"features hold NaN or infinite values (row {row}: {f[row].tolist()})")
    return f
