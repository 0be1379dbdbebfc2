"""The exploration dataset: one SQLite file per object.

Each push is committed in its own transaction (WAL journal), so a run that
is interrupted by Ctrl-C, a kill or a crash loses at most the push in flight
and the file stays readable. Opening an existing file for writing resumes it
(appends), but only for the same object.

One process writes a file at a time: the writer holds an ``flock`` on it,
which the kernel drops when the writer ends, however it ends. A run the
next writer finds still "running" was therefore killed, and is marked
"aborted". Before writing, SQLite's quick check must pass: a damaged file
is refused and left as it was (so is a file whose samples table has other
columns, or that holds triggers). Reading never changes the file (SQLite may
leave its empty -wal and -shm index files beside it) and works in
a read-only folder.

Schema (version 2):
    schema(version)                       one row
    meta(key, value)                      object_name, object_spec (JSON), created_utc, pokeplan_version
    runs(id, seed, workers, requested, started_utc, config, finished_utc, status)
                                          requested: samples the run was to add; status: RUN_STATUSES
    samples(id, run_id, worker, seq, object_id, seed, timestamp,
            s, x_p, y_p, alpha_p, beta_p, d_p,        push, object frame (m, rad)
            dx, dy, dgamma,                           outcome, object frame before the push
            x0, y0, theta0, x1, y1, theta1,           world poses before and after
            homing,                                   1 if the safe zone forced the push
            rule)                                     which rule chose the push: RULES

Version 1 had no ``rule`` column. A version-1 file reads as it is (the rule
derived: "homing" where homing is 1, else "random"); a writer that resumes one
migrates it to version 2 in one transaction (add the column, fill it the same
way, set the version) when its run begins, so only after every check above
passed and only when samples are to be added: a file the writer refuses, or a
resume with nothing to add, leaves it as it was.
"""

from __future__ import annotations

import csv
import json
import math
import os
import secrets
import shutil
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .errors import DatasetError, InvalidArgument, InvalidArgumentType
from .files import atomic_write, check_output
from .objects import ObjectSpec

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no writer lock, no detection of killed runs
    fcntl = None

__all__ = ["SCHEMA_VERSION", "Sample", "Dataset", "FEATURE_COLUMNS", "TARGET_COLUMNS", "RUN_STATUSES", "RULES"]

SCHEMA_VERSION = 2  # 2: samples.rule; 1 (no rule column) is read, and migrated by a writer
FEATURE_COLUMNS = ("x_p", "y_p", "alpha_p", "beta_p", "d_p")
TARGET_COLUMNS = ("dx", "dy", "dgamma")
POSE_COLUMNS = ("x0", "y0", "theta0", "x1", "y1", "theta1")
SAMPLE_COLUMNS = (
    ("run_id", "INTEGER"), ("worker", "INTEGER"), ("seq", "INTEGER"), ("object_id", "TEXT"),
    ("seed", "INTEGER"), ("timestamp", "REAL"), ("s", "REAL"),
    *((c, "REAL") for c in FEATURE_COLUMNS), *((c, "REAL") for c in TARGET_COLUMNS),
    *((c, "REAL") for c in POSE_COLUMNS), ("homing", "INTEGER"), ("rule", "TEXT"),
)
_NAMES = tuple(c for c, _ in SAMPLE_COLUMNS)
_NAMES_V1 = _NAMES[:-1]  # version 1: no rule column
_RULE_V1 = "CASE WHEN homing != 0 THEN 'homing' ELSE 'random' END"  # a version-1 sample's rule
_INT_COLUMNS = tuple(c for c, t in SAMPLE_COLUMNS if t == "INTEGER")
_REAL_COLUMNS = tuple(c for c, t in SAMPLE_COLUMNS if t == "REAL")
_LOCK_WAIT_S = 2.0  # a writer waits this long for readers' momentary test of its lock (and a creator racing it)

RULES = {
    "random": "uniform random push inside the safe zone",
    "homing": "random push that points home: the safe zone forced it",
    "active": "chosen by ensemble disagreement among uniform candidates inside the safe zone",
    "active_homing": "chosen by ensemble disagreement among homing candidates (outside the safe zone)",
}

RUN_STATUSES = {
    "running": "being written now",
    "complete": "wrote every sample it was asked for",
    "stopped": "the object passed the emergency radius",
    "interrupted": "Ctrl-C or SIGTERM; what it wrote is kept",
    "worker_lost": "a worker process ended without finishing (killed?); the run stopped",
    "error": "a worker raised an error; the run stopped",
    "aborted": "the writer was killed (SIGKILL, a crash): found still running by a later open",
}


@dataclass(frozen=True)
class Sample:
    """One explored push and its outcome.

    features: (5,) <x_p, y_p, alpha_p, beta_p, d_p> in the object frame.
    s: arc-length parameter of the contact. displacement: (3,) SE(2) in the
    object frame before the push. pose_before/pose_after: (3,) world poses.
    rule: which rule chose the push, one of :data:`RULES`; None (the default)
    derives it from ``homing`` ("homing" or "random").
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
    rule: str | None = None

    def __post_init__(self):
        if self.rule is None:
            object.__setattr__(self, "rule", "homing" if self.homing else "random")
        elif self.rule not in RULES:
            raise InvalidArgument(f"rule must be one of {', '.join(RULES)}, got {self.rule!r:.30}")
        elif bool(self.homing) != self.rule.endswith("homing"):
            raise InvalidArgument(f"rule {self.rule!r} with homing={bool(self.homing)}: a homing rule is a push "
                                  "the safe zone forced, and only that")


class Dataset:
    """A pokeplan dataset file. Use :meth:`create` to write, :meth:`open` to read."""

    def __init__(self, path: Path, conn: sqlite3.Connection, spec: ObjectSpec, writable: bool,
                 lock_fd: int | None = None, version: int = SCHEMA_VERSION):
        self.path = path
        self.version = version  # the file's schema version (a writer's begin_run migrates a version-1 file to 2)
        self._select = ", ".join(_NAMES if version >= 2 else (*_NAMES_V1, f"{_RULE_V1} AS rule"))
        self._conn = conn
        self.spec = spec
        self.writable = writable
        self._lock_fd = lock_fd
        self.aborted_runs: list[int] = []  # runs found "running" with no writer, marked "aborted" on opening

    # --- opening ---------------------------------------------------------------
    @classmethod
    def create(cls, path, spec: ObjectSpec) -> "Dataset":
        """Open ``path`` for appending, creating it if needed.

        Takes the file's writer lock (one writer at a time), runs SQLite's
        quick check and marks runs that were killed before they finished as
        "aborted". Raises DatasetError, leaving the file as it was, if the file
        holds another object, is not a pokeplan dataset, is damaged, is being
        written by another process, or cannot be written. Two processes that
        create the same new file at once get one complete file: the second
        opens it like any existing file.
        """
        from .objects import load_object

        path = _as_path(path)
        spec = load_object(spec)
        if path.is_dir():
            raise DatasetError(f"{path} is a directory, not a dataset file")
        parent = path.parent
        if parent.exists() and not parent.is_dir():
            raise DatasetError(f"cannot create {path}: {parent} is not a directory")
        if not path.exists():
            if not parent.exists():
                try:
                    parent.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise DatasetError(f"cannot create directory {parent}: {exc.strerror}") from None
            if not os.access(parent, os.W_OK):
                raise DatasetError(f"cannot write {path}: directory {parent} is not writable")
            _create_file(path, spec)
        return cls._open_writer(path, spec)

    @classmethod
    def open(cls, path, writable: bool = False) -> "Dataset":
        """Open an existing dataset (read-only unless ``writable``).

        Reading works in a read-only folder and never changes the file. A
        damaged file (SQLite's quick check fails) or a file that is not a
        pokeplan dataset raises DatasetError. ``writable=True`` is
        :meth:`create` without the object check.
        """
        path = _as_path(path)
        if writable:
            return cls._open_writer(path, None)
        conn, spec, version = _open_checked(path, "cannot read it")
        return cls(path, conn, spec, writable=False, version=version)

    @classmethod
    def _open_writer(cls, path: Path, spec: ObjectSpec | None) -> "Dataset":
        """Lock, check (read-only), then open for writing; nothing is written before every check passed."""
        if path.is_dir():
            raise DatasetError(f"{path} is a directory, not a dataset file")
        if not path.is_file():
            raise DatasetError(f"dataset {path} does not exist")
        if not os.access(path, os.W_OK):
            raise DatasetError(f"cannot append to {path}: the file is read-only")
        if not os.access(path.parent, os.W_OK):
            raise DatasetError(f"cannot append to {path}: its folder {path.parent} is not writable "
                               f"(SQLite keeps its write-ahead log {path.name}-wal beside the file)")
        lock_fd, locked = _lock_writer(path)
        try:
            conn, have, version = _open_checked(path, "refusing to write to it (the file is left as it was)",
                                                writing=True)
            conn.close()
            if spec is not None and have.fingerprint() != spec.fingerprint():
                what = f"object {have.name!r}" if have.name != spec.name else f"a different spec of {have.name!r}"
                raise DatasetError(f"{path} holds {what}; cannot append pushes of {spec.name!r} (use another --out)")
            try:
                conn = sqlite3.connect(str(path))
                _pragmas(conn)
            except sqlite3.Error as exc:
                raise DatasetError(f"cannot append to {path}: {exc}") from None
            ds = cls(path, conn, have, writable=True, lock_fd=lock_fd, version=version)
        except BaseException:
            if lock_fd is not None:
                os.close(lock_fd)
            raise
        if locked:  # with the lock held, a "running" run has no writer left: it was killed
            try:
                ds.aborted_runs = ds._mark_aborted_runs()
            except BaseException:
                ds.close()
                raise
        return ds

    # --- writing ----------------------------------------------------------------
    def _write(self, sql: str, params=()) -> sqlite3.Cursor:
        if not self.writable:
            raise DatasetError(f"{self.path} was opened read-only")
        try:
            with self._conn:
                return self._conn.execute(sql, params)
        except (sqlite3.Error, OverflowError) as exc:
            raise DatasetError(f"cannot write to {self.path}: {exc}") from None

    def begin_run(self, seed: int, workers: int, requested: int, config: dict) -> int:
        """Record the start of an exploration run; returns its id. ``requested``: samples it is to add."""
        if self.version < SCHEMA_VERSION:  # the first write of a new run: a version-1 file becomes version 2
            _migrate_v1(self._conn, self.path)
            self.version = SCHEMA_VERSION
            self._select = ", ".join(_NAMES)
        cur = self._write(
            "INSERT INTO runs (seed, workers, requested, started_utc, config, status) "
            "VALUES (?, ?, ?, ?, ?, 'running')",
            (seed, workers, requested, _utc(), json.dumps(config, sort_keys=True)),
        )
        return int(cur.lastrowid)

    def end_run(self, run_id: int, status: str, note: str | None = None):
        """Record how a run ended: one of :data:`RUN_STATUSES`, and optionally a ``note`` (e.g. which
        Ray workers died and were replaced). The ``note`` column is added to the runs table the
        first time a note is written (older readers ignore it)."""
        self._write("UPDATE runs SET finished_utc = ?, status = ? WHERE id = ?", (_utc(), status, run_id))
        if note:
            if not self._has_note_column():
                self._write("ALTER TABLE runs ADD COLUMN note TEXT")
            self._write("UPDATE runs SET note = ? WHERE id = ?", (str(note), run_id))

    def _has_note_column(self) -> bool:
        return any(r[1] == "note" for r in self._rows("PRAGMA table_info(runs)"))

    def append(self, run_id: int, sample: Sample):
        """Write one sample in its own transaction."""
        f, d, a, b = sample.features, sample.displacement, sample.pose_before, sample.pose_after
        row = (run_id, sample.worker, sample.seq, self.spec.name, sample.seed, sample.timestamp, sample.s,
               *map(float, f), *map(float, d), *map(float, a), *map(float, b), int(sample.homing), sample.rule)
        self._write(f"INSERT INTO samples ({', '.join(_NAMES)}) VALUES ({', '.join('?' * len(_NAMES))})", row)

    def _mark_aborted_runs(self) -> list[int]:
        """Mark runs left "running" by a writer that is gone; their end time is their last sample's."""
        ids = [r[0] for r in self._rows("SELECT id FROM runs WHERE status = 'running' ORDER BY id")]
        if ids:
            self._write(
                "UPDATE runs SET status = 'aborted', finished_utc = COALESCE((SELECT strftime("
                "'%Y-%m-%dT%H:%M:%SZ', MAX(timestamp), 'unixepoch') FROM samples WHERE samples.run_id = runs.id), "
                "started_utc) WHERE status = 'running'"
            )
        return ids

    # --- reading ----------------------------------------------------------------
    def _rows(self, sql: str, params=()) -> list:
        try:
            return self._conn.execute(sql, params).fetchall()
        except sqlite3.Error as exc:
            raise _read_error(self.path, exc) from None

    def __len__(self) -> int:
        return int(self._rows("SELECT COUNT(*) FROM samples")[0][0])

    def count_run(self, run_id: int) -> int:
        """Samples written by run ``run_id``."""
        return int(self._rows("SELECT COUNT(*) FROM samples WHERE run_id = ?", (run_id,))[0][0])

    def num_runs(self) -> int:
        return int(self._rows("SELECT COUNT(*) FROM runs")[0][0])

    def runs(self) -> list[dict]:
        """The exploration runs, oldest first: id, seed, workers, requested, started_utc, finished_utc,
        status and samples (how many it wrote); and note, where a run wrote one (:meth:`end_run`).

        A run still "running" whose writer is gone (killed) reads as "aborted"
        even before a writer opens the file and records that.
        """
        counts = dict(self._rows("SELECT run_id, COUNT(*) FROM samples GROUP BY run_id"))
        keys = ("id", "seed", "workers", "requested", "started_utc", "finished_utc", "status")
        if self._has_note_column():
            keys += ("note",)
        out = [dict(zip(keys, r)) for r in
               self._rows(f"SELECT {', '.join(keys)} FROM runs ORDER BY id")]
        stale = None
        for r in out:
            r["samples"] = int(counts.get(r["id"], 0))
            if r["status"] == "running" and not self.writable:
                if stale is None:
                    stale = not _writer_alive(self.path)
                if stale:
                    r["status"] = "aborted"
        return out

    def object_ids(self) -> list[str]:
        return [r[0] for r in self._rows("SELECT DISTINCT object_id FROM samples")]

    def meta(self) -> dict:
        return dict(self._rows("SELECT key, value FROM meta"))

    def rule_counts(self) -> dict[str, int]:
        """Samples per rule (:data:`RULES`, in that order; rules with no sample are left out)."""
        rule = "rule" if self.version >= 2 else _RULE_V1
        counts = dict(self._rows(f"SELECT {rule}, COUNT(*) FROM samples GROUP BY 1"))
        return {r: int(counts.pop(r)) for r in RULES if r in counts} | \
            {str(k): int(v) for k, v in counts.items()}  # a foreign value, shown as it is

    def check_values(self):
        """Raise DatasetError naming the first sample with a non-number (text, NULL, inf) where one belongs."""
        names = (*_REAL_COLUMNS, *_INT_COLUMNS)
        conds = [f"typeof({c}) NOT IN ('real', 'integer') OR abs({c}) = 9e999" for c in _REAL_COLUMNS]
        conds += [f"typeof({c}) != 'integer'" for c in _INT_COLUMNS]
        bad = self._rows(f"SELECT id, {', '.join(names)} FROM samples WHERE {' OR '.join(f'({c})' for c in conds)} "
                         "ORDER BY id LIMIT 1")
        if not bad:
            if self.version >= 2:
                self._check_rules()
            return
        sample_id, *values = bad[0]
        for name, v in zip(names, values):
            integer = name in _INT_COLUMNS
            ok = (type(v) is int) if integer else (type(v) in (int, float) and math.isfinite(v))
            if not ok:
                shown = "no value (NULL)" if v is None else repr(v if not isinstance(v, str) or len(v) <= 40
                                                                  else v[:40] + "...")
                raise DatasetError(f"{self.path}: sample {sample_id} has {shown} in column {name}, where "
                                   f"{'an integer' if integer else 'a finite number'} belongs (edited or damaged "
                                   "file)")

    def _check_rules(self):
        known = ", ".join(f"'{r}'" for r in RULES)
        bad = self._rows(f"SELECT id, rule FROM samples WHERE rule IS NULL OR rule NOT IN ({known}) "
                         "ORDER BY id LIMIT 1")
        if bad:
            sample_id, v = bad[0]
            shown = "no value (NULL)" if v is None else repr(v if not isinstance(v, str) or len(v) <= 40
                                                              else v[:40] + "...")
            raise DatasetError(f"{self.path}: sample {sample_id} has {shown} in column rule, where one of "
                               f"{', '.join(RULES)} belongs (edited or damaged file)")

    def arrays(self) -> dict[str, np.ndarray]:
        """All samples as arrays, in insertion order.

        Keys: ``features`` (N, 5), ``displacement`` (N, 3), ``pose_before`` and
        ``pose_after`` (N, 3), ``s`` (N,), ``homing`` (N,) bool, ``rule`` (N,)
        str (:data:`RULES`; derived from ``homing`` in a version-1 file),
        ``run_id``, ``worker``, ``seq``, ``seed`` (N,) int, ``timestamp`` (N,).
        Raises DatasetError if a sample holds something else than a number
        (or a rule that is not one of :data:`RULES`).
        """
        self.check_values()
        rows = self._rows(f"SELECT {self._select} FROM samples ORDER BY id")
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
            "rule": np.array([str(r) for r in col["rule"]], dtype=str),
            "run_id": col["run_id"].astype(np.int64),
            "worker": col["worker"].astype(np.int64),
            "seq": col["seq"].astype(np.int64),
            "seed": col["seed"].astype(np.int64),
            "timestamp": col["timestamp"].astype(float),
        }

    def to_csv(self, path):
        """Write every sample as CSV (one header line, one row per sample); never over this dataset."""
        check_output(path, [self.path], "csv_path")
        self.check_values()
        rows = self._rows(f"SELECT id, {self._select} FROM samples ORDER BY id")
        atomic_write(path, lambda fh: _write_csv(fh, ("id", *_NAMES), rows), text=True, error=DatasetError,
                     inputs=[self.path], name="csv_path")

    def to_npz(self, path):
        """Write :meth:`arrays` plus the object spec (JSON string) as a NumPy .npz; never over this dataset."""
        check_output(path, [self.path], "npz_path")
        arrays = self.arrays()
        arrays["object_spec"] = np.array(json.dumps(self.spec.to_dict()))
        atomic_write(path, lambda fh: np.savez(fh, **arrays), error=DatasetError, inputs=[self.path],
                     name="npz_path")

    def close(self):
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._lock_fd is not None:  # after the connection: its last checkpoint happens under the lock
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _create_file(path: Path, spec: ObjectSpec):
    """Build a new dataset beside ``path`` and link it into place in one step.

    Readers and a second creator never see a half-made file; if another
    process created ``path`` first, its file is kept (and opened as a resume).
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    try:
        conn = sqlite3.connect(str(tmp))
        try:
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
        finally:
            conn.close()
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass  # another process made it first: theirs is complete, use it
        except OSError:  # a file system without hard links: copy into a new file instead
            _copy_new(tmp, path)
    except sqlite3.Error as exc:
        raise DatasetError(f"cannot create dataset {path}: {exc}") from None
    except OSError as exc:
        raise DatasetError(f"cannot create dataset {path}: {exc.strerror or exc}") from None
    finally:
        for f in (tmp, tmp.with_name(tmp.name + "-journal")):
            try:
                f.unlink()
            except OSError:
                pass


def _copy_new(src: Path, dst: Path):
    try:
        fd = os.open(dst, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except FileExistsError:
        return
    with os.fdopen(fd, "wb") as out, open(src, "rb") as fh:
        shutil.copyfileobj(fh, out)
        out.flush()
        os.fsync(out.fileno())


def _open_checked(path: Path, action: str, writing: bool = False) -> tuple[sqlite3.Connection, ObjectSpec, int]:
    """A read-only connection to a checked pokeplan dataset, its object spec and its schema version.

    Checks: an SQLite header, SQLite's quick check (``action`` says what a
    damaged file means for the caller), the schema and the object spec.
    """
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
        what = "an empty file" if not head else "not an SQLite file"
        raise DatasetError(f"{path} is not a pokeplan dataset ({what})")
    conn = _connect_read_only(path, action)
    try:
        try:
            problems = [r[0] for r in conn.execute("PRAGMA quick_check(5)").fetchall()]
        except sqlite3.DatabaseError as exc:
            if _is_damage(exc):
                problems = [str(exc)]
            else:
                raise
        if problems != ["ok"]:
            raise DatasetError(f"{path} is damaged (SQLite: {'; '.join(problems)[:200]}); {action}. "
                               f"`sqlite3 {path} .recover` may rescue what is left")
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        missing = [t for t in ("schema", "meta", "runs", "samples") if t not in tables]
        if missing:
            raise DatasetError(f"{path} is not a pokeplan dataset (no table {missing[0]})")
        row = conn.execute("SELECT version FROM schema").fetchone()
        version = row[0] if row else None
        if type(version) is not int or version < 1:
            raise DatasetError(f"{path} is not a pokeplan dataset (its schema version is {version!r})")
        if version > SCHEMA_VERSION:
            raise DatasetError(f"{path} has dataset schema {version}; this pokeplan reads up to "
                               f"{SCHEMA_VERSION} (upgrade pokeplan)")
        names = _NAMES if version >= 2 else _NAMES_V1
        cols = [r[1] for r in conn.execute("PRAGMA table_info(samples)")]
        missing_cols = [c for c in ("id", *names) if c not in cols]
        if missing_cols:
            raise DatasetError(f"{path} is not a pokeplan dataset (its samples table has no column "
                               f"{', '.join(sorted(missing_cols))[:80]})")
        if writing and cols != ["id", *names]:  # a reader takes the columns it knows; a writer needs exactly them
            raise DatasetError(f"{path} has a samples table with other columns than pokeplan's (schema {version}); "
                               "refusing to write to it")
        triggers = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'trigger'")]
        if writing and triggers:
            raise DatasetError(f"{path} is not a pokeplan dataset (it holds triggers: {', '.join(triggers)[:60]}); "
                               "refusing to write to it")
        meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
    except sqlite3.Error as exc:
        conn.close()
        if _is_damage(exc):
            raise DatasetError(f"{path} is damaged ({exc}); {action}") from None
        raise DatasetError(f"{path} is not a pokeplan dataset ({exc})") from None
    except BaseException:
        conn.close()
        raise
    try:
        spec = ObjectSpec.from_dict(json.loads(meta["object_spec"]))
    except Exception as exc:
        conn.close()
        raise DatasetError(f"{path}: its object spec cannot be read ({exc})") from None
    return conn, spec, version


def _migrate_v1(conn: sqlite3.Connection, path: Path):
    """Version 1 -> 2 in one transaction: add samples.rule, derive it from homing, set the version.

    Called by a writer with the lock held and every check passed; on any error
    the transaction rolls back and the file stays a version-1 file.
    """
    try:
        conn.execute("BEGIN IMMEDIATE")
        try:
            conn.execute("ALTER TABLE samples ADD COLUMN rule TEXT")
            conn.execute(f"UPDATE samples SET rule = {_RULE_V1}")
            conn.execute("UPDATE schema SET version = 2")
            conn.commit()
        except BaseException:
            conn.rollback()
            raise
    except sqlite3.Error as exc:
        raise DatasetError(f"cannot migrate {path} to dataset schema 2 (left at schema 1): {exc}") from None


def _connect_read_only(path: Path, action: str) -> sqlite3.Connection:
    """A read-only connection that never writes the file, in a read-only folder too.

    A WAL database needs its ``-shm`` index beside it; where the folder is
    read-only and there is no write-ahead log, SQLite can read the file as
    immutable (nobody can be writing it: a writer could not create its log).
    """
    uri = path.absolute().as_uri()
    try:
        conn = sqlite3.connect(f"{uri}?mode=ro", uri=True)
        try:
            conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
            return conn
        except sqlite3.Error:
            conn.close()
            raise
    except sqlite3.OperationalError as exc:
        if os.access(path.parent, os.W_OK):
            raise DatasetError(f"cannot read {path}: {exc}") from None
        first = exc
    except sqlite3.DatabaseError as exc:
        if _is_damage(exc):
            raise DatasetError(f"{path} is damaged ({exc}); {action}") from None
        raise DatasetError(f"{path} is not a pokeplan dataset ({exc})") from None
    wal = path.with_name(path.name + "-wal")
    if wal.exists() and wal.stat().st_size > 0:
        raise DatasetError(f"cannot read {path} ({first}): its folder is read-only and {wal.name} holds samples "
                           "not yet in the file; copy both files to a writable folder")
    try:
        conn = sqlite3.connect(f"{uri}?mode=ro&immutable=1", uri=True)
        conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
        return conn
    except sqlite3.Error as exc:
        raise _read_error(path, exc) from None


def _as_path(path) -> Path:
    if not isinstance(path, (str, os.PathLike)) or not str(path):
        raise InvalidArgumentType(f"path must be a dataset file path, got {type(path).__name__} {path!r:.40}")
    return Path(path)


def _is_damage(exc: sqlite3.Error) -> bool:
    """SQLITE_CORRUPT or SQLITE_NOTADB: the file's pages do not make sense."""
    return (getattr(exc, "sqlite_errorcode", 0) & 0xFF) in (11, 26)


def _read_error(path: Path, exc: sqlite3.Error) -> DatasetError:
    if _is_damage(exc):
        return DatasetError(f"{path} is damaged ({exc}); `sqlite3 {path} .recover` may rescue what is left")
    return DatasetError(f"cannot read {path}: {exc}")


def _lock_writer(path: Path) -> tuple[int | None, bool]:
    """Take the file's writer lock (``flock``, released by the kernel when the writer dies, even by SIGKILL).

    Returns the descriptor that holds it and whether it is held (False where
    the file system has no locks). Readers never block a writer: they test
    the lock with a shared lock for a moment, which a writer waits out.
    """
    if fcntl is None:
        return None, False
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise DatasetError(f"cannot open {path}: {exc.strerror}") from None
    deadline = time.monotonic() + _LOCK_WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd, True
        except BlockingIOError:
            if time.monotonic() > deadline:
                os.close(fd)
                raise DatasetError(f"{path} is being written by another process (another pokeplan explore?); "
                                   "wait for it to finish or use another --out") from None
            time.sleep(0.02)
        except OSError:  # no locks on this file system
            os.close(fd)
            return None, False


def _writer_alive(path: Path) -> bool:
    """Whether a process holds the writer lock (True where it cannot be told)."""
    if fcntl is None:
        return True
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def _pragmas(conn: sqlite3.Connection):
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")  # durable against process crashes in WAL mode


def _utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _write_csv(fh, header, rows):
    w = csv.writer(fh)
    w.writerow(header)
    w.writerows(rows)
