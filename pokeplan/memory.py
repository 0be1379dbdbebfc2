"""What earlier runs of one object observed, carried into the next run (an object's memory).

Online adaptation (:mod:`pokeplan.adapt`) learns an object during a run and
forgets it when the run ends, so every run of an object whose centre of mass
nobody measured starts with the wrong model again. An :class:`ObjectMemory`
keeps the executed pushes of a run (features ⟨x_p, y_p, α_p, β_p, d_p⟩ in the
object frame, m and rad) with their observed displacements (object frame before
the push: m, m, rad); the next run's adapter replays them before its first plan
(:meth:`pokeplan.execute.Executor.run` with ``memory=``), so it plans with what
the earlier runs learned, and the run appends its own pushes.

The memory holds observations, not a model: any model of the same footprint
replays them (a change of model or adaptation method loses nothing), and the
adapter's ``window`` (its last pushes) bounds how many it uses. The footprint is
checked, the object is not (a real robot cannot tell two boxes apart): keep one
memory per physical object. ``label`` names that object (the CLI stores the
simulated object's name, refuses another's memory and claims an unlabelled one).
It keeps the last ``MAX_REMEMBERED`` pushes (the largest window).

File: JSON, ``{"format": 1, "label", "footprint": vertices (M, 2) m, "pushes":
[{"run", "features" (5,), "displacement" (3,)}, ...]}``, written atomically.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import InvalidArgument, InvalidArgumentType, PokeplanError
from .files import atomic_write
from .objects import ObjectSpec

__all__ = ["ObjectMemory", "ObjectMemoryError", "MEMORY_FORMAT"]

MEMORY_FORMAT = 1
MAX_MEMORY_BYTES = 64 * 1024 * 1024
MAX_REMEMBERED = 10_000  # pushes kept (the largest adaptation window); older ones are dropped


class ObjectMemoryError(PokeplanError):
    """A memory file that cannot be read, or one of another object."""


class ObjectMemory:
    """The executed pushes of earlier runs of one object (see the module docstring).

    Args:
        spec: the object's :class:`ObjectSpec` (its footprint is what is checked).
        label: which physical object (free text; "" when not known).
    """

    def __init__(self, spec: ObjectSpec, label: str = ""):
        if not isinstance(spec, ObjectSpec):
            raise InvalidArgumentType(f"spec must be an ObjectSpec, got {type(spec).__name__}")
        if not isinstance(label, str):
            raise InvalidArgumentType(f"label must be a string, got {type(label).__name__}")
        if len(label) > 200:
            raise InvalidArgument(f"label must be at most 200 characters, got {len(label)}")
        self.footprint = np.array(spec.contour.vertices, float)
        self.label = label
        self._features: list[np.ndarray] = []
        self._displacements: list[np.ndarray] = []
        self._runs: list[int] = []

    def __len__(self) -> int:
        return len(self._features)

    @property
    def runs(self) -> int:
        """How many runs added the remembered pushes."""
        return len(set(self._runs))

    @property
    def next_run(self) -> int:
        """The run index the next run's pushes get (one more than the last's)."""
        return (max(self._runs) + 1) if self._runs else 0

    @property
    def features(self) -> np.ndarray:
        """(n, 5) features of the remembered pushes, oldest first."""
        return np.array(self._features, float).reshape(-1, 5)

    @property
    def displacements(self) -> np.ndarray:
        """(n, 3) observed displacements (object frame before each push: m, m, rad)."""
        return np.array(self._displacements, float).reshape(-1, 3)

    def fits(self, spec: ObjectSpec, atol: float = 1e-6) -> bool:
        """True when ``spec`` has this memory's footprint."""
        return spec.same_footprint(self.footprint, atol)

    def check(self, spec: ObjectSpec) -> None:
        """InvalidArgument unless ``spec`` has this memory's footprint."""
        if not self.fits(spec):
            raise InvalidArgument(f"the memory{' of ' + repr(self.label)[:60] if self.label else ''} holds pushes of a "
                                  f"footprint ({len(self.footprint)} vertices) other than that of {spec.name!r}")

    def add(self, features, displacement, run: int | None = None) -> bool:
        """Remember one push: features (5,) ⟨x_p, y_p, α_p, β_p, d_p⟩ (object frame, m and rad) and the
        observed displacement (3,) (object frame before the push: m, m, rad); ``run`` defaults to
        :attr:`next_run`. Returns False (and remembers nothing) for non-finite values (a lost track)."""
        f = np.asarray(features, float).reshape(5)
        y = np.asarray(displacement, float).reshape(3)
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(y))):
            return False
        self._runs.append(self.next_run if run is None else int(run))
        self._features.append(f)
        self._displacements.append(y)
        if len(self._features) > MAX_REMEMBERED:
            del self._features[0], self._displacements[0], self._runs[0]
        return True

    # --- files -----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"format": MEMORY_FORMAT, "label": self.label, "footprint": self.footprint.tolist(),
                "pushes": [{"run": r, "features": f.tolist(), "displacement": y.tolist()}
                           for r, f, y in zip(self._runs, self._features, self._displacements)]}

    def save(self, path, inputs=()) -> Path:
        """Write the memory to ``path`` (JSON) atomically: a failed write keeps the old file."""
        text = json.dumps(self.to_dict())
        return atomic_write(path, lambda fh: fh.write(text), text=True, error=ObjectMemoryError, what="memory",
                            inputs=inputs, name="memory")

    @classmethod
    def load(cls, path, spec: ObjectSpec, label: str | None = None) -> "ObjectMemory":
        """The memory in ``path``, checked against ``spec``'s footprint and, when given, ``label``.
        ObjectMemoryError (one line) for a file that is not a memory, or is another object's."""
        path = Path(path)
        try:
            if path.stat().st_size > MAX_MEMORY_BYTES:
                raise ObjectMemoryError(f"memory {path} is larger than {MAX_MEMORY_BYTES // 2 ** 20} MiB")
            d = json.loads(path.read_text())
        except OSError as exc:
            raise ObjectMemoryError(f"cannot read memory {path}: {exc.strerror or exc}") from None
        except (ValueError, UnicodeDecodeError, RecursionError):
            raise ObjectMemoryError(f"memory {path} is not JSON (not a pokeplan memory file?)") from None
        mem = cls._from_dict(d, spec, f"memory {path}")
        if label is not None and mem.label and label and mem.label != label:
            raise ObjectMemoryError(f"memory {path} holds pushes of {mem.label!r:.60}, not {label!r:.60}; keep one "
                                    "memory per object")
        return mem

    @classmethod
    def _from_dict(cls, d, spec: ObjectSpec, where: str) -> "ObjectMemory":
        if not isinstance(d, dict) or "pushes" not in d or "footprint" not in d:
            raise ObjectMemoryError(f"{where} is not a pokeplan memory file (no footprint and pushes)")
        if d.get("format") != MEMORY_FORMAT:
            raise ObjectMemoryError(f"{where} has format {d.get('format')!r:.20}; this pokeplan reads format "
                               f"{MEMORY_FORMAT}")
        label = d.get("label", "")
        if not isinstance(label, str) or len(label) > 200:
            raise ObjectMemoryError(f"{where}: the label must be a string of at most 200 characters")
        mem = cls(spec, label)
        try:
            fp = np.asarray(d["footprint"], float)
        except (TypeError, ValueError):
            raise ObjectMemoryError(f"{where}: the footprint is not a list of (x, y) vertices") from None
        if not spec.same_footprint(fp):
            raise ObjectMemoryError(f"{where} holds pushes of a footprint other than that of {spec.name!r}")
        pushes = d["pushes"]
        if not isinstance(pushes, list):
            raise ObjectMemoryError(f"{where}: pushes must be a list")
        for i, p in enumerate(pushes):
            try:
                f = np.asarray(p["features"], float).reshape(5)
                y = np.asarray(p["displacement"], float).reshape(3)
                run = p["run"]
            except (TypeError, ValueError, KeyError, IndexError, OverflowError):
                raise ObjectMemoryError(f"{where}: push {i} needs run, features (5 numbers) and displacement "
                                        "(3 numbers)") from None
            if not (isinstance(run, int) and not isinstance(run, bool) and 0 <= run < 2 ** 62):
                raise ObjectMemoryError(f"{where}: push {i}'s run must be a whole number from 0")
            if not mem.add(f, y, run):
                raise ObjectMemoryError(f"{where}: push {i} has a non-finite value")
        return mem
