"""The dataset never damages data and never answers a bad file with a traceback.

Damaged pages, text where numbers belong, read-only folders, two creators racing.
"""

import hashlib
import json
import random
import re
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest
from click.testing import CliRunner

from pokeplan.cli import main
from pokeplan.dataset import Dataset
from pokeplan.errors import DatasetError
from pokeplan.explore import explore
from pokeplan.objects import load_object
from helpers import one_line_error as _one_line_error


def _sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def explored(tmp_path_factory):
    """A real 20-sample exploration of the uniform box (copied by each test that changes it)."""
    path = tmp_path_factory.mktemp("explored") / "d.sqlite"
    explore(load_object("box_uniform"), 20, path, seed=0, workers=1)
    return path


def _files(folder) -> list[str]:
    """The files in ``folder`` besides SQLite's own -wal and -shm (a reader may leave those)."""
    return sorted(p.name for p in Path(folder).iterdir() if not p.name.endswith(("-wal", "-shm")))


def _copy(explored, dst) -> Path:
    shutil.copyfile(explored, dst)
    return Path(dst)


def _damaged(explored, tmp_path) -> Path:
    """A dataset of 640 samples (the real 20, copied) with 4 KB in its middle overwritten."""
    path = _copy(explored, tmp_path / "d.sqlite")
    conn = sqlite3.connect(path)
    cols = [r[1] for r in conn.execute("PRAGMA table_info(samples)") if r[1] != "id"]
    with conn:
        for _ in range(5):
            conn.execute(f"INSERT INTO samples ({', '.join(cols)}) SELECT {', '.join(cols)} FROM samples")
    conn.close()  # the last connection checkpoints the log into the file
    assert not Path(f"{path}-wal").exists()
    size = path.stat().st_size
    assert size > 100_000
    with open(path, "r+b") as fh:
        fh.seek(size // 2)
        fh.write(random.Random(1).randbytes(4096))
    return path


# --- a damaged file ------------------------------------------------------------------------------
def test_explore_refuses_a_damaged_file_and_leaves_it_untouched(explored, tmp_path):
    path = _damaged(explored, tmp_path)
    before = _sha(path)
    with pytest.raises(DatasetError, match="is damaged"):
        explore(load_object("box_uniform"), 700, path, workers=1)
    with pytest.raises(DatasetError, match="is damaged"):
        Dataset.create(path, load_object("box_uniform"))
    res = CliRunner().invoke(main, ["explore", "--samples", 700, "--workers", 1, "--out", str(path)])
    assert "is damaged" in _one_line_error(res) and "left as it was" in res.output
    assert _sha(path) == before


@pytest.mark.parametrize("args", [
    ["dataset", "info", "{path}"],
    ["dataset", "info", "{path}", "--json"],
    ["dataset", "export", "{path}", "--csv", "{tmp}/d.csv"],
    ["dataset", "export", "{path}", "--npz", "{tmp}/d.npz"],
    ["dataset", "plot", "{path}", "--out", "{tmp}/d.png"],
    ["fit", "{path}", "--out", "{tmp}/m.safetensors", "--epochs", "2"],
])
def test_reading_a_damaged_file_is_one_line(explored, tmp_path, args):
    path = _damaged(explored, tmp_path)
    before = _sha(path)
    res = CliRunner().invoke(main, [a.format(path=path, tmp=tmp_path) for a in args])
    assert "is damaged" in _one_line_error(res)
    assert _sha(path) == before
    assert _files(tmp_path) == ["d.sqlite"]  # no output, no temporary file


# --- text where a number belongs ------------------------------------------------------------------
@pytest.mark.parametrize("column,value,msg", [
    ("dx", "'abc'", "sample 3 has 'abc' in column dx"),
    ("x0", "NULL", "sample 3 has no value (NULL) in column x0"),
    ("seq", "'seven'", "sample 3 has 'seven' in column seq"),
    ("d_p", "9e999", "sample 3 has inf in column d_p"),
])
def test_text_in_a_numeric_column_is_one_line(explored, tmp_path, column, value, msg):
    path = _copy(explored, tmp_path / "d.sqlite")
    conn = sqlite3.connect(path)
    with conn:
        conn.execute(f"UPDATE samples SET {column} = {value} WHERE id = 3")
    conn.close()
    with Dataset.open(path) as ds, pytest.raises(DatasetError, match=re.escape(msg)):
        ds.arrays()
    with Dataset.open(path) as ds, pytest.raises(DatasetError, match=re.escape(msg)):
        ds.to_csv(tmp_path / "d.csv")
    for args in (["dataset", "info", str(path)], ["dataset", "export", str(path), "--csv", str(tmp_path / "d.csv")],
                 ["fit", str(path), "--out", str(tmp_path / "m.safetensors"), "--epochs", "2"]):
        assert msg in _one_line_error(CliRunner().invoke(main, args))
    assert _files(tmp_path) == ["d.sqlite"]


# --- a read-only folder ----------------------------------------------------------------------------
_AS_NOBODY = """
import json, os, sys
from pokeplan.dataset import Dataset
from pokeplan.errors import PokeplanError
from pokeplan.explore import explore
from pokeplan.objects import load_object
spec = load_object("box_uniform")
path, folder = sys.argv[1], os.path.dirname(sys.argv[1])
if os.geteuid() == 0:  # root ignores permission bits: become nobody (everything is imported already)
    os.setgid(65534)
    os.setuid(65534)
out = {}
with Dataset.open(path) as ds:
    out["samples"] = len(ds)
    out["features"] = ds.arrays()["features"].shape[0]
    out["runs"] = [r["status"] for r in ds.runs()]
for name, call in (("append", lambda: explore(spec, 30, path, workers=1)),
                   ("create", lambda: Dataset.create(path, spec)),
                   ("new", lambda: explore(spec, 5, os.path.join(folder, "new.sqlite"), workers=1))):
    try:
        call()
        out[name] = "written"
    except PokeplanError as exc:
        out[name] = str(exc)
print(json.dumps(out))
"""


def test_a_read_only_folder_reads_fine_and_refuses_writes_correctly(explored):
    folder = Path(tempfile.mkdtemp(prefix="pokeplan-ro-", dir="/tmp"))  # nobody cannot reach pytest's tmp_path
    try:
        path = _copy(explored, folder / "d.sqlite")
        path.chmod(0o666)  # only the folder is read-only
        folder.chmod(0o555)
        before = _sha(path)
        res = subprocess.run([sys.executable, "-c", _AS_NOBODY, str(path)], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        out = json.loads(res.stdout)
        assert out["samples"] == out["features"] == 20 and out["runs"] == ["complete"]
        for key in ("append", "create"):
            assert "folder" in out[key] and "is not writable" in out[key] and "not a pokeplan dataset" not in out[key]
        assert "is not writable" in out["new"]
        assert _sha(path) == before
        assert sorted(p.name for p in folder.iterdir()) == ["d.sqlite"]
    finally:
        folder.chmod(0o755)
        shutil.rmtree(folder)


# --- two creators of one new file -----------------------------------------------------------------------
def test_two_processes_creating_one_new_file_both_get_it(tmp_path):
    spec = load_object("box_uniform")
    for i in range(8):
        path = tmp_path / f"d{i}.sqlite"
        barrier, results = threading.Barrier(2), [None, None]

        def create(k):
            barrier.wait()
            try:
                with Dataset.create(path, spec) as ds:
                    results[k] = ("ok", len(ds))
            except DatasetError as exc:
                results[k] = ("error", str(exc))

        threads = [threading.Thread(target=create, args=(k,)) for k in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert results == [("ok", 0), ("ok", 0)], results
        with Dataset.open(path) as ds:
            assert ds.spec.name == "box_uniform" and len(ds) == 0
    assert _files(tmp_path) == [f"d{i}.sqlite" for i in range(8)]  # no temporary files


def test_two_explores_racing_for_one_new_file(tmp_path):
    path = tmp_path / "d.sqlite"
    cmd = [sys.executable, "-m", "pokeplan.cli", "explore", "--samples", "3", "--workers", "1", "--out", str(path)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=60) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert "Traceback" not in err and "not an SQLite file" not in err and "not a pokeplan dataset" not in err
        # the loser either finds the work done (it waited for the lock) or is told who holds the file
        assert p.returncode == 0 or "being written by another process" in err, (out, err)
    assert any(p.returncode == 0 for p in procs)
    with Dataset.open(path) as ds:
        assert len(ds) == 3
