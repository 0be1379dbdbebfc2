"""Exploration tells the truth: killed workers, killed or terminated writers, re-runs, bad arguments.

Real PyBullet explorations with a few samples, real SQLite files, real signals.
"""

import math
import multiprocessing as mp
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from pokeplan.cli import main
from pokeplan.dataset import Dataset
from pokeplan.errors import DatasetError, ExplorationStopped, PokeplanError
from pokeplan.explore import ExploreConfig, SafeZone, explore
from pokeplan.objects import PushBounds, load_object
from helpers import one_line_error as _one_line_error
from helpers import wait_for_samples as _wait_for_samples


def _cli(*args):
    return [sys.executable, "-m", "pokeplan.cli", *map(str, args)]


def _workers_of(pid):
    """The exploration worker processes of ``pid`` (not multiprocessing's resource tracker)."""
    out = []
    for child in open(f"/proc/{pid}/task/{pid}/children").read().split():
        try:
            cmd = open(f"/proc/{child}/cmdline", "rb").read()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            out.append(int(child))
    return out


def _runs(path):
    conn = sqlite3.connect(path)
    try:
        return conn.execute("SELECT id, status, requested FROM runs ORDER BY id").fetchall()
    finally:
        conn.close()


# --- (a) a worker killed with kill -9 ------------------------------------------------------------
def test_a_killed_worker_stops_the_run_and_says_so(tmp_path):
    path = tmp_path / "d.sqlite"
    spec = load_object("box_uniform")
    killed = []

    def progress(sample, counts):
        if counts["written"] >= 10 and not killed:
            victim = mp.active_children()[0]
            os.kill(victim.pid, signal.SIGKILL)
            killed.append(victim.pid)

    with pytest.raises(ExplorationStopped, match="killed by SIGKILL") as info:
        explore(spec, 200, path, seed=0, workers=2, progress=progress)
    s = info.value.summary
    assert killed and s.status == "worker_lost" and s.exit_code == 3
    assert 10 <= s.written < 200 and s.requested == 200
    assert f"{s.written} of the 200 samples" in str(info.value)
    with Dataset.open(path) as ds:
        assert len(ds) == s.written == s.total_in_file
    assert _runs(path) == [(1, "worker_lost", 200)]
    # the same call again finishes the job: 200 in all, not 200 more
    s2 = explore(spec, 200, path, seed=0, workers=2)
    assert s2.status == "complete" and s2.written == 200 - s.written and s2.total_in_file == 200
    assert _runs(path) == [(1, "worker_lost", 200), (2, "complete", 200 - s.written)]


def test_cli_exits_3_when_a_worker_is_killed(tmp_path):
    path = tmp_path / "d.sqlite"
    proc = subprocess.Popen(_cli("explore", "--samples", 100_000, "--workers", 2, "--out", path),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait_for_samples(path, 10) >= 10
        workers = _workers_of(proc.pid)
        assert len(workers) == 2
        os.kill(workers[0], signal.SIGKILL)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 3, (out, err)
    assert "Traceback" not in err
    assert "killed by SIGKILL" in err and "worker_lost" in err and "run the same command again" in err
    assert out.startswith("worker_lost: ")
    with Dataset.open(path) as ds:
        n = len(ds)
    assert n < 100_000 and _runs(path)[0][1] == "worker_lost"


# --- (c) a writer killed by SIGKILL or stopped by SIGTERM -------------------------------------------
def test_sigterm_stops_like_ctrl_c(tmp_path, monkeypatch):
    monkeypatch.setattr("pokeplan.dataset._LOCK_WAIT_S", 0.3)  # how long a second writer waits for the lock
    path = tmp_path / "d.sqlite"
    proc = subprocess.Popen(_cli("explore", "--samples", 100000, "--out", path),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        count = _wait_for_samples(path, 20)
        assert count >= 20
        workers = _workers_of(proc.pid)
        # while it runs: its run reads "running", and a second writer is refused, file untouched
        with Dataset.open(path) as ds:
            assert ds.runs()[0]["status"] == "running"
        with pytest.raises(DatasetError, match="being written by another process"):
            Dataset.create(path, load_object("box_uniform"))
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert out.startswith("interrupted: ")
    assert _runs(path)[0][1] == "interrupted"
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    conn.close()
    with Dataset.open(path) as ds:
        assert len(ds) >= count
    deadline = time.time() + 10
    while time.time() < deadline and any(os.path.exists(f"/proc/{w}") for w in workers):
        time.sleep(0.1)
    assert not any(os.path.exists(f"/proc/{w}") for w in workers)  # its workers went with it


def test_a_run_killed_by_sigkill_is_marked_aborted_when_the_file_is_next_opened(tmp_path):
    path = tmp_path / "d.sqlite"
    proc = subprocess.Popen(_cli("explore", "--samples", 100000, "--workers", 1, "--out", path),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _wait_for_samples(path, 10) >= 10
    finally:
        proc.kill()
        proc.wait()
    assert _runs(path)[0][1] == "running"  # what the file says
    with Dataset.open(path) as ds:  # reading tells the truth without writing
        n = len(ds)
        assert [r["status"] for r in ds.runs()] == ["aborted"]
        assert ds.runs()[0]["samples"] == n
    assert _runs(path)[0][1] == "running"
    res = CliRunner().invoke(main, ["dataset", "info", str(path), "--json"])
    assert res.exit_code == 0 and '"run_status": {"aborted": 1}' in res.output
    # the next writer records it
    s = explore(load_object("box_uniform"), n + 3, path, workers=1)
    assert s.written == 3 and s.total_in_file == n + 3
    assert [r[1] for r in _runs(path)] == ["aborted", "complete"]


# --- (d) --samples is the total to reach; --add adds -------------------------------------------------
def test_running_the_same_command_again_completes_instead_of_doubling(tmp_path):
    spec = load_object("box_uniform")
    path = tmp_path / "d.sqlite"
    assert explore(spec, 10, path, workers=1).written == 10
    again = explore(spec, 10, path, workers=1)
    assert again.status == "complete" and again.run_id is None and again.written == 0
    assert again.total_in_file == 10 and "already holds 10 samples" in again.message
    assert explore(spec, 14, path, workers=1).written == 4
    added = explore(spec, 3, path, workers=1, add=True)
    assert added.written == 3 and added.total_in_file == 17 and added.target == 17
    assert [r[2] for r in _runs(path)] == [10, 4, 3]  # runs record what each was to add

    res = CliRunner().invoke(main, ["explore", "--samples", 17, "--workers", 1, "--out", str(path)])
    assert res.exit_code == 0 and "already holds 17 samples" in res.output
    res = CliRunner().invoke(main, ["explore", "--add", 2, "--workers", 1, "--out", str(path), "--json"])
    assert res.exit_code == 0 and '"total_in_file": 19' in res.output
    line = _one_line_error(CliRunner().invoke(main, ["explore", "--samples", 30, "--add", 2, "--out", str(path)]))
    assert "not both" in line
    assert "must be positive" in _one_line_error(CliRunner().invoke(main, ["explore", "--add", 0, "--out",
                                                                            str(path)]))
    with Dataset.open(path) as ds:
        assert len(ds) == 19


# --- bad arguments: one clear error, nothing written ------------------------------------------------
@pytest.mark.parametrize("kwargs,msg", [
    ({"seed": -1}, "seed must be a non-negative integer"),
    ({"seed": 2**64}, "seed must be a non-negative integer"),
    ({"seed": 1.5}, "seed must be a non-negative integer"),
    ({"samples": 0}, "samples must be at least 1"),
    ({"samples": -4}, "samples must be at least 1"),
    ({"samples": 10**20}, "samples must be at most"),
    ({"samples": 2.5}, "samples must be an integer"),
    ({"workers": 0}, "workers must be at least 1"),
    ({"workers": -1}, "workers must be at least 1"),
    ({"workers": 10**6}, "workers must be at most"),
    ({"config": "fast"}, "config must be an ExploreConfig"),
])
def test_bad_arguments_are_refused_before_the_file_is_touched(tmp_path, kwargs, msg):
    args = {"samples": 5, **kwargs}
    samples = args.pop("samples")
    with pytest.raises(PokeplanError, match=msg):
        explore(load_object("box_uniform"), samples, tmp_path / "d.sqlite", **args)
    assert not (tmp_path / "d.sqlite").exists()


@pytest.mark.parametrize("kwargs,msg", [
    ({"safe_radius": math.nan}, "safe_radius must be a finite number"),
    ({"emergency_radius": math.nan}, "emergency_radius must be a finite number"),
    ({"emergency_radius": math.inf}, "emergency_radius must be a finite number"),
    ({"safe_radius": 0.3, "emergency_radius": 0.3}, "safe_radius < emergency_radius"),
    ({"safe_radius": 0.4, "emergency_radius": 0.3}, "safe_radius < emergency_radius"),
    ({"centre": (math.nan, 0.0)}, "centre x must be a finite number"),
    ({"return_cone": math.nan}, "return_cone must be a finite number"),
])
def test_safe_zone_validation(kwargs, msg):
    with pytest.raises(PokeplanError, match=msg):
        SafeZone(**kwargs)


def test_explore_config_validation():
    with pytest.raises(PokeplanError, match="d_max must be a finite number, got inf"):
        ExploreConfig(bounds=PushBounds(d_max=math.inf))
    with pytest.raises(PokeplanError, match="zone must be a SafeZone"):
        ExploreConfig(zone=(0.1, 0.2))


def test_push_bounds_validation():
    with pytest.raises(PokeplanError, match="d_min <= d_max"):
        PushBounds(d_min=0.1, d_max=0.05)
    with pytest.raises(PokeplanError):
        PushBounds(d_max=math.nan)


@pytest.mark.parametrize("args,msg", [
    (["--seed", "-1"], "--seed must be a non-negative integer"),
    (["--workers", "100000"], "--workers must be at most 64"),
    (["--workers", "-2"], "--workers must be at least 1"),
    (["--samples", "100000000000000000000"], "samples must be at most"),
    (["--d-max", "inf"], "--d-max must be a finite number"),
    (["--d-max", "nan"], "--d-max must be a finite number, got nan"),
    (["--d-min", "0.1", "--d-max", "0.05"], "d_min <= d_max"),
    (["--safe-radius", "0.3", "--emergency-radius", "0.3"], "safe_radius < emergency_radius"),
    (["--safe-radius", "nan"], "--safe-radius must be a finite number"),
])
def test_cli_bad_arguments_are_one_line(tmp_path, args, msg):
    out = tmp_path / "d.sqlite"
    assert msg in _one_line_error(CliRunner().invoke(main, ["explore", "--out", str(out), *args]))
    assert not out.exists()
