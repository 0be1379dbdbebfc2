"""No command destroys its input: output = input is refused in the library, by path and by inode;
names never become paths unchecked."""

import hashlib
import os
import shutil

import pytest
from click.testing import CliRunner

from pokeplan.cli import main
from pokeplan.errors import ObjectSpecError, OutputIsInput
from pokeplan.files import atomic_write, check_output, safe_slug, same_file
from pokeplan.model import default_models_dir, load_model
from pokeplan.objects import load_object


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_same_file_by_path_symlink_and_hardlink(tmp_path):
    a = tmp_path / "a.bin"
    a.write_bytes(b"x")
    (tmp_path / "sym").symlink_to(a)
    os.link(a, tmp_path / "hard")
    (tmp_path / "sub").mkdir()
    assert same_file(a, tmp_path / "sub" / ".." / "a.bin")
    assert same_file(a, tmp_path / "sym") and same_file(a, tmp_path / "hard")
    assert not same_file(a, tmp_path / "other")


def test_atomic_write_refuses_an_input_and_an_existing_dataset(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("keep me")
    os.link(src, tmp_path / "alias.txt")
    for target in (src, tmp_path / "alias.txt"):
        with pytest.raises(OutputIsInput, match="same file as the input"):
            atomic_write(target, lambda fh: fh.write(b"gone"), inputs=[src])
    db = tmp_path / "d.sqlite"
    db.write_bytes(b"SQLite format 3\x00" + bytes(100))
    with pytest.raises(OutputIsInput, match="existing SQLite file"):
        atomic_write(db, lambda fh: fh.write(b"gone"))
    assert src.read_text() == "keep me" and db.read_bytes().startswith(b"SQLite format 3")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alias.txt", "d.sqlite", "in.txt"]  # no temp left


def test_a_model_never_replaces_its_dataset(tmp_path):
    model = load_model("box_uniform")
    data = tmp_path / "data.bin"
    data.write_bytes(b"training data")
    model.meta["dataset"] = str(data)
    with pytest.raises(OutputIsInput):
        model.save(data)
    other = tmp_path / "elsewhere.bin"
    other.write_bytes(b"x")
    os.link(other, tmp_path / "link.safetensors")
    with pytest.raises(OutputIsInput):
        model.save(tmp_path / "link.safetensors", inputs=[other])
    assert data.read_bytes() == b"training data" and other.read_bytes() == b"x"


def test_cli_outputs_that_are_inputs_through_a_hard_link(tmp_path):
    model = tmp_path / "m.safetensors"
    shutil.copy(default_models_dir() / "box_uniform.safetensors", model)
    os.link(model, tmp_path / "plot.png")
    before = _sha(model)
    res = CliRunner().invoke(main, ["plan", "--goal", "0.2,0,0", "--model", str(model), "--plot",
                                    str(tmp_path / "plot.png")])
    assert res.exit_code == 2 and "same file as the input" in res.stderr
    assert _sha(model) == before


def test_pushnet_convert_refuses_its_own_input(tmp_path):
    from pokeplan.pushnet import convert

    ck = tmp_path / "w.pth.tar"
    ck.write_bytes(b"not read at all")
    with pytest.raises(OutputIsInput):
        convert(ck, ck)
    assert ck.read_bytes() == b"not read at all"


def test_names_never_become_paths(tmp_path, monkeypatch):
    assert safe_slug("../../x") == "x" and safe_slug("a/b\\c d") == "a_b_c_d" and safe_slug("..") == "object"
    assert safe_slug(".hidden") == "hidden" and len(safe_slug("n" * 500)) == 64
    toml = tmp_path / "o.toml"
    toml.write_text('shape = "box"\nsize = [0.1, 0.06, 0.04]\nmass = 0.4\nfriction = 0.4\nname = "../../x"\n')
    with pytest.raises(ObjectSpecError, match="'name' must be 1-64 letters"):
        load_object(toml)
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(main, ["explore", "--object", str(toml), "--samples", "2", "--workers", "1"])
    assert res.exit_code == 2 and not (tmp_path / "data").exists() and not (tmp_path.parent / "x.sqlite").exists()


def test_check_output_names_the_argument(tmp_path):
    f = tmp_path / "f"
    f.write_text("")
    with pytest.raises(OutputIsInput, match="^csv_path "):
        check_output(f, [f], "csv_path")


def test_a_datasets_journal_files_are_never_outputs(tmp_path):
    """A killed writer's last samples live in FILE-wal: writing over it would lose them."""
    import sqlite3

    db = tmp_path / "k.sqlite"
    con = sqlite3.connect(db)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    for suffix in ("-wal", "-shm", "-journal"):
        with pytest.raises(OutputIsInput, match=f"is the {suffix} file of the dataset k.sqlite"):
            check_output(tmp_path / f"k.sqlite{suffix}", [], "csv_path")
