"""The command line: real commands, one-line errors, no tracebacks."""

import json
import subprocess
import sys

import pytest
from click.testing import CliRunner

from pokeplan.cli import main


def run(*args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in res.output
    return res


def test_explore_info_export_plot(tmp_path):
    out = tmp_path / "d.sqlite"
    res = run("explore", "--object", "box_biased", "--samples", 25, "--workers", 1, "--out", out, "--json",
              "--plot", tmp_path / "e.png")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output.splitlines()[0])
    assert summary["written"] == 25 and summary["status"] == "complete"
    assert (tmp_path / "e.png").stat().st_size > 10_000
    res = run("dataset", "info", out, "--json")
    assert json.loads(res.output)["samples"] == 25
    res = run("dataset", "export", out, "--csv", tmp_path / "d.csv", "--npz", tmp_path / "d.npz")
    assert res.exit_code == 0 and (tmp_path / "d.csv").exists() and (tmp_path / "d.npz").exists()
    res = run("dataset", "plot", out, "--out", tmp_path / "f.png", "--contact", 0.3)
    assert res.exit_code == 0 and (tmp_path / "f.png").exists()


def test_objects_lists_builtins():
    res = run("objects")
    assert res.exit_code == 0 and "box_uniform" in res.output and "box_biased" in res.output


@pytest.mark.parametrize("args,msg", [
    (["explore", "--object", "sphere"], "unknown object 'sphere'"),
    (["explore", "--samples", "-5"], "--samples must be positive"),
    (["explore", "--d-min", "-0.01"], "--d-min must be >= 0.001 m, got -0.01"),
    (["explore", "--safe-radius", "0.5"], "safe_radius < emergency_radius"),
    (["dataset", "info", "missing.sqlite"], "does not exist"),
    (["dataset", "export", "missing.sqlite"], "--csv"),
])
def test_errors_are_one_line(args, msg, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = run(*args)
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("pokeplan: error:") and msg in lines[0]


def test_malformed_toml_and_bad_mesh(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('shape = "box"\nsize = [0.1, 0.1\n')
    res = run("explore", "--object", bad, "--out", tmp_path / "d.sqlite")
    assert res.exit_code == 2 and "malformed TOML" in res.output
    (tmp_path / "m.obj").write_text("garbage\n")
    mesh = tmp_path / "mesh.toml"
    mesh.write_text('shape = "mesh"\nfile = "m.obj"\nmass = 0.2\nfriction = 0.4\n')
    res = run("explore", "--object", mesh, "--out", tmp_path / "d.sqlite")
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert lines[0].startswith("pokeplan: error:") and "has no usable vertices" in lines[0]
    assert not (tmp_path / "d.sqlite").exists()


def test_existing_dataset_of_another_object_is_not_damaged(tmp_path):
    out = tmp_path / "d.sqlite"
    assert run("explore", "--samples", 5, "--workers", 1, "--out", out).exit_code == 0
    before = out.read_bytes()
    res = run("explore", "--object", "triangle", "--samples", 5, "--out", out)
    assert res.exit_code == 2 and "holds object 'box_uniform'" in res.output
    assert out.read_bytes() == before


def test_read_only_output(tmp_path):
    res = run("explore", "--samples", 5, "--out", "/proc/pokeplan.sqlite")
    assert res.exit_code == 2 and "pokeplan: error:" in res.output
    res = run("dataset", "export", "/proc/self/status", "--csv", tmp_path / "x.csv")
    assert res.exit_code == 2 and "not a pokeplan dataset" in res.output


def test_emergency_stop_exit_code(tmp_path):
    res = run("explore", "--samples", 400, "--workers", 1, "--safe-radius", 0.005, "--emergency-radius", 0.02,
              "--out", tmp_path / "d.sqlite")
    assert res.exit_code == 3 and "emergency radius" in res.output


def test_console_script_prints_no_banner(tmp_path):
    res = subprocess.run([sys.executable, "-m", "pokeplan.cli", "explore", "--samples", "4", "--out",
                          str(tmp_path / "d.sqlite")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "complete: 4 samples" in res.stdout
    assert "pybullet build time" not in res.stdout + res.stderr


def test_import_is_light():
    code = ("import sys, pokeplan; pokeplan.load_object('box_uniform'); "
            "print(sorted(m for m in ('pybullet', 'torch', 'ompl', 'matplotlib') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "[]"


def test_scenes_lists_builtins():
    res = run("scenes")
    assert res.exit_code == 0 and "wall_gap" in res.output and "wall north (box)" in res.output


@pytest.mark.parametrize("extra, message", [
    (["--policy", "grp", "--replan", "prediction"], "--replan, --track and --optimize-iterations are for --policy kayser"),
    (["--policy", "grp", "--no-track"], "--replan, --track and --optimize-iterations are for --policy kayser"),
    (["--optimize", "none", "--optimize-iterations", "50"], "--optimize-iterations needs --optimize first or all"),
    (["--replan", "sometimes"], "Invalid value for '--replan'"),
])
def test_run_refuses_replanning_options_it_would_ignore(extra, message):
    res = CliRunner().invoke(main, ["run", "--goal", "0.2,0,0", *extra])
    assert res.exit_code == 2 and message in res.output + (res.stderr or "")
