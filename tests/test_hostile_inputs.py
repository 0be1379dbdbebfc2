"""Careless and hostile input through the real CLI: one clear line, exit code 2, nothing on disk changed.

Each case is a command line (with files the case writes first). The test runs
it through the real command group and asserts: exit code 2, exactly one
non-empty line on stderr starting ``pokeplan: error:``, no traceback, nothing
on stdout, and every file in the case's folder (a dataset, a model, the
inputs) byte-identical afterwards, with no file added or removed.
"""

from __future__ import annotations

import hashlib
import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pokeplan.cli import main
from pokeplan.explore import explore
from pokeplan.model import default_models_dir
from pokeplan.objects import load_object

BOX = 'shape = "box"\nsize = [0.1, 0.06, 0.04]\nmass = 0.4\nfriction = 0.4\n'
MESH = 'shape = "mesh"\nfile = "{file}"\nmass = 0.2\nfriction = 0.4\n'
CUBE_OBJ = "".join(f"v {x} {y} {z}\n" for x in (0, 0.05) for y in (0, 0.05) for z in (0, 0.05)) + \
    "f 1 2 4\nf 1 4 3\nf 5 6 8\nf 5 8 7\n"
DEEP = "a = " + "[" * 3000 + "]" * 3000 + "\n"


@pytest.fixture(scope="module")
def shared_data(tmp_path_factory):
    """A small real dataset (60 pushes) and the shipped box model, copied into each case's folder."""
    d = tmp_path_factory.mktemp("hostile_shared")
    path = d / "d.sqlite"
    explore(load_object("box_uniform"), 60, path, seed=3, workers=1)
    return path


def _model_file(path: Path, metadata: dict | None = None, tensors: dict | None = None, raw_meta: str | None = None):
    """A safetensors file with the shipped box model's tensors and the given (broken) metadata."""
    from safetensors.numpy import load_file, save_file

    t = load_file(str(default_models_dir() / "box_uniform.safetensors"))
    if tensors:
        t.update(tensors)
    meta = raw_meta if raw_meta is not None else json.dumps(metadata)
    save_file(t, str(path), metadata={"pokeplan_model": meta})


def _shipped_meta() -> dict:
    from safetensors import safe_open

    with safe_open(str(default_models_dir() / "box_uniform.safetensors"), "np") as f:
        return json.loads(f.metadata()["pokeplan_model"])


def _meta_with(**changes) -> dict:
    m = _shipped_meta()
    for key, value in changes.items():
        if "." in key:
            outer, inner = key.split(".")
            m[outer] = dict(m[outer], **{inner: value})
        else:
            m[key] = value
    return m


def _damage(path: Path, offset: int = 4096, size: int = 4096):
    raw = bytearray(path.read_bytes())
    rng = random.Random(7)
    for i in range(offset, min(offset + size, len(raw))):
        raw[i] = rng.randrange(256)
    path.write_bytes(bytes(raw))


def _text_in_numeric(path: Path):
    import sqlite3

    con = sqlite3.connect(path)
    con.execute("UPDATE samples SET dx = 'lots' WHERE id = 3")
    con.commit()
    con.close()


def _sql(*statements):
    def run(path: Path):
        import sqlite3

        con = sqlite3.connect(path)
        for st in statements:
            con.execute(st)
        con.commit()
        con.close()
    return run


LONG = "a" * 300  # longer than a file name may be (255 bytes)

# (id, files: {name: text | bytes | callable(folder)}, argv with {d} for the folder and {data} / {model})
CASES = [
    # --- arguments -------------------------------------------------------------------------------
    ("explore-negative-seed", {}, "explore --seed -1 --samples 3 --workers 1 --out {d}/x.sqlite"),
    ("explore-d-max-inf", {}, "explore --d-max inf --samples 3 --out {d}/x.sqlite"),
    ("explore-d-max-nan", {}, "explore --d-max nan --samples 3 --out {d}/x.sqlite"),
    ("explore-d-min-above-d-max", {}, "explore --d-min 0.09 --d-max 0.02 --samples 3 --out {d}/x.sqlite"),
    ("explore-beta-huge", {}, "explore --beta-max 3 --samples 3 --out {d}/x.sqlite"),
    ("explore-zero-samples", {}, "explore --samples 0 --out {d}/x.sqlite"),
    ("explore-no-workers", {}, "explore --workers 0 --samples 3 --out {d}/x.sqlite"),
    ("explore-safe-radius-nan", {}, "explore --safe-radius nan --samples 3 --out {d}/x.sqlite"),
    ("explore-plot-is-dataset", {}, "explore --samples 3 --workers 1 --out {data} --plot {data}"),
    ("plan-negative-seed", {}, "plan --goal 0.3,0.1,0 --seed -1"),
    ("plan-goal-angle-1e300", {}, "plan --goal 0.3,0.1,1e300 --time-limit 2"),
    ("plan-goal-two-numbers", {}, "plan --goal 0.3,0.1"),
    ("plan-goal-words", {}, "plan --goal a,b,c"),
    ("plan-start-nan", {}, "plan --goal 0.3,0.1,0 --start nan,0,0"),
    ("plan-goal-off-table", {}, "plan --goal 3,0,0"),
    ("plan-tolerance-nan", {}, "plan --goal 0.3,0.1,0 --position-tolerance nan"),
    ("plan-tolerance-negative", {}, "plan --goal 0.3,0.1,0 --orientation-tolerance -1"),
    ("plan-k-huge", {}, "plan --goal 0.3,0.1,0 --k 100000000 --time-limit 5"),
    ("plan-k-zero", {}, "plan --goal 0.3,0.1,0 --k 0"),
    ("plan-k-not-a-number", {}, "plan --goal 0.3,0.1,0 --k abc"),
    ("plan-unknown-option", {}, "plan --goal 0.3,0.1,0 --bogus 1"),
    ("plan-missing-goal", {}, "plan"),
    ("unknown-command", {}, "nosuch"),
    ("unknown-global-option", {}, "--bogus"),
    ("dataset-info-missing-path", {}, "dataset info"),
    ("plan-iterations-zero", {}, "plan --goal 0.3,0.1,0 --max-iterations 0"),
    ("plan-time-nan", {}, "plan --goal 0.3,0.1,0 --time-limit nan"),
    ("plan-time-inf-no-budget", {}, "plan --goal 0.3,0.1,0 --time-limit inf"),
    ("plan-sst", {}, "plan --goal 0.3,0.1,0 --planner sst"),
    ("plan-pushnet-without-scorer", {"w.pth.tar": b"junk"}, "plan --goal 0.3,0.1,0 --pushnet {d}/w.pth.tar"),
    ("plan-scorer-pushnet-no-file", {}, "plan --goal 0.3,0.1,0 --scorer pushnet"),
    ("plan-plot-is-model", {}, "plan --goal 0.3,0.1,0 --model {model} --plot {model}"),
    ("plan-unknown-model", {}, "plan --goal 0.3,0.1,0 --model ../../etc/passwd"),
    ("run-grp-with-pushnet-scorer", {}, "run --goal 0.2,0,0 --policy grp --scorer pushnet"),
    ("run-triangle-with-box-model", {}, "run --goal 0.2,0,0 --object triangle --model box_uniform"),
    ("run-zero-budget", {}, "run --goal 0.2,0,0 --max-pushes 0"),
    ("run-threshold-nan", {}, "run --goal 0.2,0,0 --position-threshold nan"),
    ("run-record-is-model", {}, "run --goal 0.2,0,0 --model {model} --record {model}"),
    ("bench-no-workers", {}, "bench --workers 0 --quick --out {d}/b"),
    ("bench-zero-trials", {}, "bench --trials 0 --out {d}/b"),
    ("bench-huge-trials", {}, "bench --trials 100000000 --out {d}/b"),
    ("bench-unknown-task", {}, "bench --tasks fly --quick --out {d}/b"),
    ("bench-unknown-model", {}, "bench --objects box_uniform:nope --quick --out {d}/b"),
    ("bench-footprint-mismatch", {}, "bench --objects triangle:box_uniform --quick --out {d}/b"),
    ("bench-unknown-scene", {}, "bench --scenes moon --quick --out {d}/b"),
    ("bench-pushnet-without-file", {}, "bench --policies pushnet --quick --out {d}/b"),
    ("fit-negative-seed", {}, "fit {data} --out {d}/m.safetensors --seed -1 --epochs 2"),
    ("fit-lr-1e12", {}, "fit {data} --out {d}/m.safetensors --lr 1e12 --epochs 2"),
    ("fit-hidden-zero", {}, "fit {data} --out {d}/m.safetensors --hidden 0"),
    ("fit-hidden-words", {}, "fit {data} --out {d}/m.safetensors --hidden wide"),
    ("fit-hidden-huge", {}, "fit {data} --out {d}/m.safetensors --hidden 100000000"),
    ("fit-batch-zero", {}, "fit {data} --out {d}/m.safetensors --batch-size 0"),
    ("fit-eta-nan", {}, "fit {data} --out {d}/m.safetensors --eta nan"),
    ("fit-negative-search", {}, "fit {data} --out {d}/m.safetensors --search -3"),
    ("fit-out-is-data", {}, "fit {data} --out {data} --epochs 2"),
    ("fit-plot-is-data", {}, "fit {data} --out {d}/m.safetensors --plot {data} --epochs 2"),
    ("fit-out-is-directory", {}, "fit {data} --out {d} --epochs 2"),
    ("export-csv-is-data", {}, "dataset export {data} --csv {data}"),
    ("export-npz-is-data", {}, "dataset export {data} --npz {data}"),
    ("export-csv-is-the-wal", {}, "dataset export {data} --csv {data}-wal"),
    ("fit-out-is-the-wal", {}, "fit {data} --out {data}-wal --epochs 2"),
    ("dataset-plot-is-data", {}, "dataset plot {data} --out {data}"),
    ("dataset-plot-contact-nan", {}, "dataset plot {data} --out {d}/p.png --contact nan"),
    ("dataset-plot-contact-past-1", {}, "dataset plot {data} --out {d}/p.png --contact 1.5"),
    ("evaluate-plot-is-data", {}, "evaluate {model} {data} --plot {data}"),
    ("evaluate-plot-is-model", {}, "evaluate {model} {data} --plot {model}"),
    ("collect-negative", {}, "pushnet collect --sequences -1 --out {d}/c.npz"),
    ("collect-zero-steps", {}, "pushnet collect --sequences 1 --steps 0 --out {d}/c.npz"),
    ("pushnet-import-out-is-input", {"w.pth.tar": b"junk"}, "pushnet import {d}/w.pth.tar --out {d}/w.pth.tar"),
    ("pushnet-evaluate-junk", {"w.pth.tar": b"\x80\x02junk"}, "pushnet evaluate {d}/w.pth.tar {data}"),
    ("pushnet-train-junk", {"s.npz": b"junk"}, "pushnet train {d}/s.npz --out {d}/o.safetensors"),
    # --- object files ----------------------------------------------------------------------------
    ("object-not-utf8", {"o.toml": BOX.encode() + b'name = "\xff"\n'}, "objects {d}/o.toml"),
    ("object-deep-nesting", {"o.toml": DEEP}, "objects {d}/o.toml"),
    ("object-name-traversal", {"o.toml": BOX + 'name = "../../x"\n'}, "explore --object {d}/o.toml --samples 2"),
    ("object-name-not-a-string", {"o.toml": BOX + "name = 3\n"}, "objects {d}/o.toml"),
    ("object-size-string", {"o.toml": BOX.replace("[0.1, 0.06, 0.04]", '"big"')}, "objects {d}/o.toml"),
    ("object-1000-km-box", {"o.toml": BOX.replace("[0.1, 0.06, 0.04]", "[1e6, 1e6, 0.04]")}, "objects {d}/o.toml"),
    ("object-1-micron-box", {"o.toml": BOX.replace("[0.1, 0.06, 0.04]", "[1e-6, 1e-6, 0.04]")},
     "objects {d}/o.toml"),
    ("object-negative-mass", {"o.toml": BOX.replace("mass = 0.4", "mass = -1")}, "objects {d}/o.toml"),
    ("object-huge-mass", {"o.toml": BOX.replace("mass = 0.4", "mass = 1e9")}, "objects {d}/o.toml"),
    ("object-friction-inf", {"o.toml": BOX.replace("friction = 0.4", "friction = inf")}, "objects {d}/o.toml"),
    ("object-unknown-field", {"o.toml": BOX + "colour = 'red'\n"}, "objects {d}/o.toml"),
    ("object-com-outside", {"o.toml": BOX + "com_offset = [0.2, 0.0]\n"}, "objects {d}/o.toml"),
    ("object-polygon-points-strings", {"o.toml": 'shape = "polygon"\npoints = ["a", "b", "c"]\nheight = 0.04\n'
                                                 "mass = 0.2\nfriction = 0.4\n"}, "objects {d}/o.toml"),
    ("object-polygon-concave", {"o.toml": 'shape = "polygon"\npoints = [[0,0],[0.1,0],[0.02,0.02],[0,0.1]]\n'
                                          "height = 0.04\nmass = 0.2\nfriction = 0.4\n"}, "objects {d}/o.toml"),
    ("object-shape-list", {"o.toml": 'shape = ["box"]\n'}, "objects {d}/o.toml"),
    ("mesh-scale-string", {"o.toml": MESH.format(file="c.obj") + 'scale = "2"\n', "c.obj": CUBE_OBJ},
     "objects {d}/o.toml"),
    ("mesh-scale-negative", {"o.toml": MESH.format(file="c.obj") + "scale = -1\n", "c.obj": CUBE_OBJ},
     "objects {d}/o.toml"),
    ("mesh-random-bytes-obj", {"o.toml": MESH.format(file="r.obj"),
                               "r.obj": bytes(random.Random(0).randrange(256) for _ in range(3000))},
     "objects {d}/o.toml"),
    ("mesh-random-bytes-stl", {"o.toml": MESH.format(file="r.stl"),
                               "r.stl": bytes(random.Random(1).randrange(256) for _ in range(3000))},
     "objects {d}/o.toml"),
    ("mesh-unknown-suffix", {"o.toml": MESH.format(file="r.xyz"), "r.xyz": "1 2 3\n"}, "objects {d}/o.toml"),
    ("mesh-missing", {"o.toml": MESH.format(file="none.obj")}, "objects {d}/o.toml"),
    ("mesh-two-vertices", {"o.toml": MESH.format(file="t.obj"), "t.obj": "v 0 0 0\nv 1 0 0\n"},
     "objects {d}/o.toml"),
    ("mesh-file-is-number", {"o.toml": 'shape = "mesh"\nfile = 3\nmass = 0.2\nfriction = 0.4\n'},
     "objects {d}/o.toml"),
    # --- scene files -----------------------------------------------------------------------------
    ("scene-workspace-number", {"s.toml": "workspace = 3\n"}, "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-obstacles-numbers", {"s.toml": "obstacles = [1, 2]\n"}, "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-obstacles-table", {"s.toml": "[obstacles]\ntype = 'box'\n"}, "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-deep-nesting", {"s.toml": DEEP}, "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-not-utf8", {"s.toml": b"[workspace]\nx = [-0.5, 0.5]\n# \xfe\xff\n"},
     "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-type-number", {"s.toml": "[[obstacles]]\ntype = 5\ncenter = [0.2, 0]\n"},
     "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-box-1000-km", {"s.toml": "[[obstacles]]\ntype = 'box'\ncenter = [0.2, 0]\nsize = [1e6, 0.1]\n"},
     "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-workspace-huge", {"s.toml": "[workspace]\nx = [-1e9, 1e9]\n"}, "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-name-number", {"s.toml": "[[obstacles]]\ntype = 'cylinder'\ncenter = [0.2, 0]\nradius = 0.02\nname = 4\n"},
     "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-mesh-random-bytes", {"s.toml": "[[obstacles]]\ntype = 'mesh'\nfile = 'r.obj'\n",
                                 "r.obj": bytes(random.Random(2).randrange(256) for _ in range(2000))},
     "plan --goal 0.3,0.1,0 --scene {d}/s.toml"),
    ("scene-is-directory", {}, "plan --goal 0.3,0.1,0 --scene {d}"),
    # --- model files -----------------------------------------------------------------------------
    ("model-random-bytes", {"m.safetensors": bytes(random.Random(3).randrange(256) for _ in range(500))},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-meta-not-json", {"m.safetensors": lambda d: _model_file(d / "m.safetensors", raw_meta="{not json")},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-meta-a-list", {"m.safetensors": lambda d: _model_file(d / "m.safetensors", [1, 2, 3])},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-layers-a-string", {"m.safetensors": lambda d: _model_file(d / "m.safetensors", _meta_with(layers="3"))},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-eta-a-string", {"m.safetensors": lambda d: _model_file(d / "m.safetensors", _meta_with(**{"config.eta": "x"}))},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-hidden-a-string", {"m.safetensors": lambda d: _model_file(
        d / "m.safetensors", _meta_with(**{"config.hidden": "64"}))}, "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-object-a-list", {"m.safetensors": lambda d: _model_file(d / "m.safetensors", _meta_with(object=[1]))},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-object-bad-contour", {"m.safetensors": lambda d: _model_file(
        d / "m.safetensors", _meta_with(**{"object.contour": [[0, 0], [1, 1]]}))},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-wrong-shape", {"m.safetensors": lambda d: _model_file(
        d / "m.safetensors", _shipped_meta(), {"layer0.weight": np.zeros((3, 3), np.float32)})},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-nan-weights", {"m.safetensors": lambda d: _model_file(
        d / "m.safetensors", _shipped_meta(), {"in_low": np.full(6, np.nan)})},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-newer-format", {"m.safetensors": lambda d: _model_file(d / "m.safetensors", _meta_with(format_version=99))},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-truncated", {"m.safetensors": lambda d: (d / "m.safetensors").write_bytes(
        (default_models_dir() / "box_uniform.safetensors").read_bytes()[:3000])},
     "evaluate {d}/m.safetensors {data}"),
    # --- datasets --------------------------------------------------------------------------------
    ("dataset-random-bytes", {"x.sqlite": bytes(random.Random(4).randrange(256) for _ in range(5000))},
     "dataset info {d}/x.sqlite"),
    ("dataset-text-in-numeric-column", {"@data": _text_in_numeric}, "fit {data} --out {d}/m.safetensors"),
    ("dataset-damaged-info", {"@data": _damage}, "dataset info {data}"),
    ("dataset-damaged-export", {"@data": _damage}, "dataset export {data} --csv {d}/o.csv"),
    ("dataset-damaged-fit", {"@data": _damage}, "fit {data} --out {d}/m.safetensors"),
    ("dataset-damaged-explore", {"@data": _damage}, "explore --samples 70 --workers 1 --out {data}"),
    ("dataset-other-object", {}, "explore --object triangle --samples 70 --workers 1 --out {data}"),
    ("evaluate-other-object", {}, "evaluate triangle {data}"),
    # --- a second, fresh table's siblings --------------------------------------------------------
    ("path-too-long-object", {}, f"objects {{d}}/{LONG}.toml"),
    ("path-too-long-model", {}, f"plan --goal 0.3,0.1,0 --model {{d}}/{LONG}.safetensors"),
    ("path-too-long-dataset", {}, f"dataset info {{d}}/{LONG}.sqlite"),
    ("path-too-long-in-a-new-folder", {}, f"dataset export {{data}} --csv {{d}}/newdir/sub/{LONG}.csv"),
    ("export-under-a-file", {}, "dataset export {data} --csv {data}/o.csv"),
    ("explore-nanometre-pushes", {}, "explore --d-min 1e-9 --d-max 1e-9 --samples 3 --workers 1 --out {d}/x.sqlite"),
    ("explore-into-a-dataset-with-a-trigger", {"@data": _sql(
        "CREATE TRIGGER t BEFORE INSERT ON samples BEGIN SELECT RAISE(ABORT, 'nope'); END")},
     "explore --samples 70 --workers 1 --out {data}"),
    ("explore-into-a-dataset-without-a-column", {"@data": _sql("ALTER TABLE samples DROP COLUMN dgamma")},
     "explore --samples 70 --workers 1 --out {data}"),
    ("dataset-schema-negative", {"@data": _sql("UPDATE schema SET version = -1")}, "dataset info {data}"),
    ("dataset-rule-unknown", {"@data": _sql("UPDATE samples SET rule = 'guess' WHERE id = 5")}, "dataset info {data}"),
    ("explore-active-two-workers", {}, "explore --active ensemble --workers 2 --samples 60 --out {d}/x.sqlite"),
    ("explore-active-one-network", {}, "explore --active {model} --samples 60 --out {d}/x.sqlite"),
    ("explore-active-unknown", {}, "explore --active ensembel --samples 60 --out {d}/x.sqlite"),
    ("explore-active-setting-alone", {}, "explore --refit-every 10 --samples 60 --out {d}/x.sqlite"),
    ("explore-active-file-with-a-bad-rule", {"@data": _sql("UPDATE samples SET rule = NULL WHERE id = 5")},
     "explore --active residual --samples 70 --out {data}"),
    ("fit-plot-unknown-format", {}, "fit {data} --out {d}/m.safetensors --plot {d}/p.xyz --epochs 2"),
    ("explore-plot-unknown-format", {}, "explore --samples 2 --workers 1 --out {d}/x.sqlite --plot {d}/p.xyz"),
    ("fit-huge-values", {"@data": _sql("UPDATE samples SET dx = 1.7e308 WHERE id < 40")},
     "fit {data} --out {d}/m.safetensors --epochs 2"),
    ("model-format-negative", {"m.safetensors": lambda d: _model_file(d / "m.safetensors",
                                                                      _meta_with(format_version=-7))},
     "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("model-zero-out-scale", {"m.safetensors": lambda d: _model_file(
        d / "m.safetensors", _shipped_meta(), {"out_scale": np.zeros(3)})}, "plan --goal 0.3,0.1,0 --model {d}/m.safetensors"),
    ("object-tiny-mass", {"o.toml": BOX.replace("mass = 0.4", "mass = 1e-300")}, "objects {d}/o.toml"),
    ("object-name-false", {"o.toml": BOX + "name = false\n"}, "objects {d}/o.toml"),
    ("object-description-a-list", {"o.toml": BOX + "description = [[1, 2]]\n"}, "objects {d}/o.toml"),
    ("object-unicode-file-name", {"ö.toml": BOX}, "explore --object {d}/ö.toml --samples 2 --workers 1"),
    ("scene-huge-yaw", {"s.toml": "[[obstacles]]\ntype = 'box'\ncenter = [0.3, 0.3]\nsize = [0.05, 0.05]\nyaw = 1e300\n"},
     "plan --goal 0.1,0.1,0 --scene {d}/s.toml"),
    ("run-noise-words", {}, "run --goal 0.2,0,0 --noise obs=x"),
    ("run-noise-unknown-kind", {}, "run --goal 0.2,0,0 --noise wind=0.1,0.2"),
    ("bench-randomize-inverted", {}, "bench --quick --randomize friction=1.3:0.7 --out {d}/b"),
    ("bench-randomize-another-world", {}, "bench --quick --randomize com=0.02 --world pokeplan.worlds:make_world "
                                          "--out {d}/b"),
    ("bench-rows-a-link", {"b/rows.jsonl": lambda d: ((d / "b").mkdir(), (d / "b" / "rows.jsonl").symlink_to(d / "box.safetensors"))},
     "bench --tasks reposition --objects box_uniform --policies grp --trials 1 --workers 1 --out {d}/b"),
]


def _snapshot(folder: Path) -> dict[str, str]:
    """SHA-256 of every file; SQLite's own empty -wal / -shm index files, which a read-only
    connection to a WAL database leaves beside it, do not count."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()
            and not (p.name.endswith(("-wal", "-shm")) and (p.stat().st_size == 0 or p.name.endswith("-shm")))}


def _prepare(case_files, tmp_path: Path, shared_data: Path):
    data = tmp_path / "d.sqlite"
    shutil.copy(shared_data, data)
    model = tmp_path / "box.safetensors"
    shutil.copy(default_models_dir() / "box_uniform.safetensors", model)
    for name, content in case_files.items():
        if name == "@data":
            content(data)
        elif callable(content):
            content(tmp_path)
        elif isinstance(content, bytes):
            (tmp_path / name).write_bytes(content)
        else:
            (tmp_path / name).write_text(content)
    return data, model


@pytest.mark.parametrize("case_id,files,argv", CASES, ids=[c[0] for c in CASES])
def test_hostile_input_is_one_clear_line(case_id, files, argv, tmp_path, shared_data, monkeypatch):
    data, model = _prepare(files, tmp_path, shared_data)
    monkeypatch.chdir(tmp_path)
    before = _snapshot(tmp_path)
    args = argv.format(d=tmp_path, data=data, model=model).split()
    res = CliRunner().invoke(main, args)
    err = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert res.exit_code == 2, (res.exit_code, res.output[-400:])
    assert len(err) == 1 and err[0].startswith("pokeplan: error: "), err
    assert "Traceback" not in res.output
    assert res.stdout == "", res.stdout[-300:]
    assert _snapshot(tmp_path) == before, "a file changed, appeared or vanished"


def test_the_table_covers_every_command():
    commands = {c[2].split()[0] for c in CASES} | {" ".join(c[2].split()[:2]) for c in CASES}
    for cmd in ("explore", "plan", "run", "bench", "fit", "evaluate", "objects", "dataset info", "dataset export",
                "dataset plot", "pushnet import", "pushnet collect", "pushnet train", "pushnet evaluate"):
        assert cmd in commands, cmd
    assert len(CASES) >= 140


@pytest.mark.parametrize("argv", [
    ["plan", "--goal", "0.3,0.1,0", "--seed", "-1"],
    ["explore", "--samples", "0"],
])
def test_a_real_process_prints_one_line(argv, tmp_path):
    res = subprocess.run([sys.executable, "-m", "pokeplan.cli", *argv], capture_output=True, text=True,
                         cwd=tmp_path, timeout=120)
    assert res.returncode == 2
    assert [ln for ln in res.stderr.splitlines() if ln.strip()] == [res.stderr.strip()]
    assert res.stderr.startswith("pokeplan: error: ") and res.stdout == ""
    assert list(tmp_path.iterdir()) == []
