"""The exploration dataset: one SQLite file per object.

Each push is committed in its own transaction (WAL journal), so a run that
is interrupted by Ctrl-C, a kill or a crash loses at most the push in flight
and the file stays readable. Opening an existing file for writing resumes it
(appends), but only for the same object.

Schema (version 1):
    schema(version)                       one row
    meta(key, value)                      object_name, object_spec (JSON), created_utc, pokeplan_version
    runs(id, seed, workers, requested, started_utc, config, finished_utc, status)
    samples(id, run_id, worker, seq, object_id, seed, timestamp,
            s, x_p, y_p, alpha_p, beta_p, d_p,        push, object frame (m, rad)
            dx, dy, dgamma,                           outcome, object frame before the push
            x0, y0, theta0, x1, y1, theta1,           world poses before and after
            homing)                                1 if the safe zone forced the push
"""

from __future__ import annotations

import csv
import json
import os
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .errors import DatasetError
from .files import atomic_write
from .objects import ObjectSpec

__all__ = ["SCHEMA_VERSION", "Sample", "Dataset", "FEATURE_COLUMNS", "TARGET_COLUMNS"]

SCHEMA_VERSION = 1
FEATURE_COLUMNS = ("x_p", "y_p", "alpha_p", "beta_p", "d_p")
TARGET_COLUMNS = ("dx", "dy", "dgamma")
POSE_COLUMNS = ("x0", "y0", "theta0", "x1", "y1", "theta1")
SAMPLE_COLUMNS = (
    ("run_id", "INTEGER"), ("worker", "INTEGER"), ("seq", "INTEGER"), ("object_id", "TEXT"),
    ("seed", "INTEGER"), ("timestamp", "REAL"), ("s", "REAL"),
    *((c, "REAL") for c in FEATURE_COLUMNS), *((c, "REAL") for c in TARGET_COLUMNS),
    *((c, "REAL") for c in POSE_COLUMNS), ("homing", "INTEGER"),
)
_NAMES = tuple(c for c, _ in SAMPLE_COLUMNS)


@dataclass(frozen=True)
class Sample:
    """One explored push and its outcome.

    features: (5,) <x_p, y_p, alpha_p, beta_p, d_p> in the object frame.
    s: arc-length parameter of the contact. displacement: (3,) SE(2) in the
    object frame before the push. pose_before/pose_after: (3,) world poses.
    """

    worker: int
    seq: int
    seed: int
    s: float
    features: np.ndarray
    displacement: np.ndarray
    pose_before: np.ndarray
    pose_after: np.ndarray
    homing: bool
    timestamp: float


class Dataset:
    """A pokeplan dataset file. Use :meth:`create` to write, :meth:`open` to read."""

    def __init__(self, path: Path, conn: sqlite3.Connection, spec: ObjectSpec, writable: bool):
        self.path = path
        self._conn = conn
        self.spec = spec
        self.writable = writable

    # --- opening ---------------------------------------------------------------
    @classmethod
    def create(cls, path, spec: ObjectSpec) -> "Dataset":
        """Open ``path`` for appending, creating it if needed.

        Raises DatasetError if the file holds another object, is not a
        pokeplan dataset, or cannot be written.
        """
        path = Path(path)
        if path.is_dir():
            raise DatasetError(f"{path} is a directory, not a dataset file")
        if path.exists():
            ds = cls.open(path, writable=True)
            if ds.spec.fingerprint() != spec.fingerprint():
                other = ds.spec.name
                ds.close()
                what = f"object {other!r}" if other != spec.name else f"a different spec of {other!r}"
                raise DatasetError(f"{path} holds {what}; cannot append pushes of {spec.name!r}"
                                   " (use another --out)")
            return ds
        if not path.parent.exists():
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise DatasetError(f"cannot create directory {path.parent}: {exc.strerror}") from None
        if not os.access(path.parent, os.W_OK):
            raise DatasetError(f"cannot write {path}: directory {path.parent} is not writable")
        try:
            conn = sqlite3.connect(str(path))
            _pragmas(conn)
            with conn:
                conn.execute("CREATE TABLE schema (version INTEGER NOT NULL)")
                conn.execute("INSERT INTO schema VALUES (?)", (SCHEMA_VERSION,))
                conn.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
                conn.executemany("INSERT INTO meta VALUES (?, ?)", [
                    ("object_name", spec.name),
                    ("object_spec", json.dumps(spec.to_dict())),
                    ("created_utc", _utc()),
                    ("pokeplan_version", __version__),
                ])
                conn.execute(
                    "CREATE TABLE runs (id INTEGER PRIMARY KEY, seed INTEGER, workers INTEGER, "
                    "requested INTEGER, started_utc TEXT, config TEXT, finished_utc TEXT, status TEXT)"
                )
                cols = ", ".join(f"{n} {t}" for n, t in SAMPLE_COLUMNS)
                conn.execute(f"CREATE TABLE samples (id INTEGER PRIMARY KEY, {cols})")
        except sqlite3.Error as exc:
            raise DatasetError(f"cannot create dataset {path}: {exc}") from None
        return cls(path, conn, spec, writable=True)

    @classmethod
    def open(cls, path, writable: bool = False) -> "Dataset":
        """Open an existing dataset (read-only unless ``writable``)."""
        path = Path(path)
        if path.is_dir():
            raise DatasetError(f"{path} is a directory, not a dataset file")
        if not path.is_file():
            raise DatasetError(f"dataset {path} does not exist")
        try:
            with open(path, "rb") as fh:
                head = fh.read(16)
        except OSError as exc:
            raise DatasetError(f"cannot read {path}: {exc.strerror}") from None
        if head != b"SQLite format 3\x00":
            raise DatasetError(f"{path} is not a pokeplan dataset (not an SQLite file)")
        if writable and not os.access(path, os.W_OK):
            raise DatasetError(f"cannot append to {path}: the file is read-only")
        try:
            if writable:
                conn = sqlite3.connect(str(path))
            else:
                conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
            version = conn.execute("SELECT version FROM schema").fetchone()[0]
            meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
        except (sqlite3.Error, TypeError) as exc:
            raise DatasetError(f"{path} is not a pokeplan dataset ({exc})") from None
        if version > SCHEMA_VERSION:
            conn.close()
            raise DatasetError(f"{path} has dataset schema {version}; this pokeplan reads up to "
                               f"{SCHEMA_VERSION} (upgrade pokeplan)")
        if writable:
            _pragmas(conn)
        try:
            spec = ObjectSpec.from_dict(json.loads(meta["object_spec"]))
        except Exception as exc:
            conn.close()
            raise DatasetError(f"{path}: its object spec cannot be read ({exc})") from None
        return cls(path, conn, spec, writable=writable)

    # --- writing ----------------------------------------------------------------
    def begin_run(self, seed: int, workers: int, requested: int, config: dict) -> int:
        """Record the start of an exploration run; returns its id."""
        with self._conn:
            cur = self._conn.execute(
                "INSERT INTO runs (seed, workers, requested, started_utc, config, status) "
                "VALUES (?, ?, ?, ?, ?, 'running')",
                (seed, workers, requested, _utc(), json.dumps(config, sort_keys=True)),
            )
        return int(cur.lastrowid)

    def end_run(self, run_id: int, status: str):
        with self._conn:
            self._conn.execute("UPDATE runs SET finished_utc = ?, status = ? WHERE id = ?",
                               (_utc(), status, run_id))

    def append(self, run_id: int, sample: Sample):
        """Write one sample in its own transaction."""
        f, d, a, b = sample.features, sample.displacement, sample.pose_before, sample.pose_after
        row = (run_id, sample.worker, sample.seq, self.spec.name, sample.seed, sample.timestamp, sample.s,
               *map(float, f), *map(float, d), *map(float, a), *map(float, b), int(sample.homing))
        with self._conn:
            self._conn.execute(
                f"INSERT INTO samples ({', '.join(_NAMES)}) VALUES ({', '.join('?' * len(_NAMES))})", row
            )

    # --- reading ----------------------------------------------------------------
    def __len__(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM samples").fetchone()[0])

    def num_runs(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def object_ids(self) -> list[str]:
        return [r[0] for r in self._conn.execute("SELECT DISTINCT object_id FROM samples")]

    def meta(self) -> dict:
        return dict(self._conn.execute("SELECT key, value FROM meta").fetchall())

    def arrays(self) -> dict[str, np.ndarray]:
        """All samples as arrays, in insertion order.

        Keys: ``features`` (N, 5), ``displacement`` (N, 3), ``pose_before`` and
        ``pose_after`` (N, 3), ``s`` (N,), ``homing`` (N,) bool, ``run_id``,
        ``worker``, ``seq``, ``seed`` (N,) int, ``timestamp`` (N,).
        """
        rows = self._conn.execute(f"SELECT {', '.join(_NAMES)} FROM samples ORDER BY id").fetchall()
        t = np.array(rows, dtype=object).reshape(len(rows), len(_NAMES))
        col = {n: t[:, i] for i, n in enumerate(_NAMES)}

        def f(names):
            return np.column_stack([col[n].astype(float) for n in names]) if len(rows) else np.zeros((0, len(names)))

        return {
            "features": f(FEATURE_COLUMNS),
            "displacement": f(TARGET_COLUMNS),
            "pose_before": f(POSE_COLUMNS[:3]),
            "pose_after": f(POSE_COLUMNS[3:]),
            "s": col["s"].astype(float),
            "homing": col["homing"].astype(bool),
            "run_id": col["run_id"].astype(np.int64),
            "worker": col["worker"].astype(np.int64),
            "seq": col["seq"].astype(np.int64),
            "seed": col["seed"].astype(np.int64),
            "timestamp": col["timestamp"].astype(float),
        }

    def to_csv(self, path):
        """Write every sample as CSV (one header line, one row per sample)."""
        rows = self._conn.execute(f"SELECT id, {', '.join(_NAMES)} FROM samples ORDER BY id")
        atomic_write(path, lambda fh: _write_csv(fh, ("id", *_NAMES), rows), text=True, error=DatasetError)

    def to_npz(self, path):
        """Write :meth:`arrays` plus the object spec (JSON string) as a NumPy .npz."""
        arrays = self.arrays()
        arrays["object_spec"] = np.array(json.dumps(self.spec.to_dict()))
        atomic_write(path, lambda fh: np.savez(fh, **arrays), error=DatasetError)

    def close(self):
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _pragmas(conn: sqlite3.Connection):
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")  # durable against process crashes in WAL mode


def _utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _write_csv(fh, header, rows):
    w = csv.writer(fh)
    w.writerow(header)
    w.writerows(rows)
