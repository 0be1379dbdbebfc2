"""The SQLite store: crash safety, export, bad files."""

import csv
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from pokeplan.dataset import Dataset
from pokeplan.errors import DatasetError
from pokeplan.explore import explore
from pokeplan.objects import load_object
from helpers import wait_for_samples as _wait_for_samples


def test_killed_writer_loses_at_most_the_push_in_flight(tmp_path):
    path = tmp_path / "d.sqlite"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pokeplan.cli", "explore", "--samples", "100000", "--out", str(path), "--json"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        count = _wait_for_samples(path, 30)
        assert count >= 30, "the explorer did not write samples"
        workers = _child_pids(proc.pid)
        assert len(workers) >= 2  # two exploration workers (and multiprocessing's resource tracker)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    conn.close()
    with Dataset.open(path) as ds:
        n = len(ds)
        a = ds.arrays()
    assert n >= count
    assert np.all(np.isfinite(a["features"])) and np.all(np.isfinite(a["displacement"]))
    for w in (0, 1):  # two workers (the default): each one's pushes without gaps or half-written rows
        seq = a["seq"][a["worker"] == w]
        assert list(seq) == list(range(len(seq)))
    # the orphaned workers notice that their writer is gone and exit
    deadline = time.time() + 15
    while time.time() < deadline and _alive(workers):
        time.sleep(0.2)
    assert not _alive(workers)
    # resuming the killed file appends
    s = explore(load_object("box_uniform"), 5, path, add=True)
    assert s.total_in_file == n + 5


def _child_pids(pid):
    path = f"/proc/{pid}/task/{pid}/children"
    return [int(x) for x in open(path).read().split()] if os.path.exists(path) else []


def _alive(pids):
    """The pids that still run (a zombie, or a pid that is gone, does not)."""
    out = []
    for p in pids:
        try:
            state = open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            out.append(p)
    return out


def test_export_csv_and_npz(tmp_path):
    path = tmp_path / "d.sqlite"
    explore(load_object("hexagon"), 12, path, seed=2)
    with Dataset.open(path) as ds:
        ds.to_csv(tmp_path / "d.csv")
        ds.to_npz(tmp_path / "d.npz")
        a = ds.arrays()
    rows = list(csv.DictReader(open(tmp_path / "d.csv")))
    assert len(rows) == 12
    assert float(rows[3]["dx"]) == pytest.approx(a["displacement"][3, 0])
    assert rows[0]["object_id"] == "hexagon"
    z = np.load(tmp_path / "d.npz")
    assert np.array_equal(z["features"], a["features"])
    assert "hexagon" in str(z["object_spec"])
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary files left


def test_not_a_dataset(tmp_path):
    junk = tmp_path / "junk.sqlite"
    junk.write_text("hello")
    with pytest.raises(DatasetError, match="not a pokeplan dataset"):
        Dataset.open(junk)
    other = tmp_path / "other.sqlite"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(DatasetError, match="not a pokeplan dataset"):
        Dataset.open(other)
    with pytest.raises(DatasetError, match="does not exist"):
        Dataset.open(tmp_path / "nope.sqlite")
    with pytest.raises(DatasetError, match="directory"):
        Dataset.open(tmp_path)


def test_newer_schema_is_refused(tmp_path):
    path = tmp_path / "d.sqlite"
    explore(load_object("box_uniform"), 3, path)
    conn = sqlite3.connect(path)
    conn.execute("UPDATE schema SET version = 99")
    conn.commit()
    conn.close()
    with pytest.raises(DatasetError, match="schema 99"):
        Dataset.open(path)


def test_unwritable_output(tmp_path):
    spec = load_object("box_uniform")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(DatasetError):
        Dataset.create(blocker / "d.sqlite", spec)
    with pytest.raises(DatasetError):
        Dataset.create("/proc/pokeplan-test.sqlite", spec)
    if os.geteuid() != 0:  # root ignores permission bits
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(DatasetError, match="not writable"):
            Dataset.create(ro / "d.sqlite", spec)


def test_ctrl_c_stops_cleanly_and_keeps_the_samples(tmp_path):
    path = tmp_path / "d.sqlite"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pokeplan.cli", "explore", "--samples", "100000", "--out", str(path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    try:
        count = _wait_for_samples(path, 20)
        assert count >= 20
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "interrupted" in out
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    assert conn.execute("SELECT status FROM runs").fetchone()[0] == "interrupted"
    conn.close()
    with Dataset.open(path) as ds:
        assert len(ds) >= count


def test_a_run_may_end_with_a_note_the_runs_table_keeps(tmp_path, spec):
    path = tmp_path / "n.sqlite"
    with Dataset.create(path, spec) as ds:
        first = ds.begin_run(0, 1, 10, {})
        ds.end_run(first, "complete")
        assert "note" not in ds.runs()[0]  # a file that never got a note has no such column
        second = ds.begin_run(1, 2, 10, {})
        ds.end_run(second, "complete", note="worker 1 was lost after 3 of its 5 samples and replaced")
    with Dataset.open(path) as ds:
        runs = ds.runs()
    assert runs[0]["note"] is None and runs[1]["note"].startswith("worker 1 was lost")
    assert [r["status"] for r in runs] == ["complete", "complete"]
