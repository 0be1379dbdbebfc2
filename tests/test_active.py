"""Active exploration in a real PyBullet world, with real ensembles, into real SQLite files."""

import hashlib
import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pokeplan.active import ActiveChooser, ActiveOptions, local_penalty, resolve_model
from pokeplan.cli import main
from pokeplan.composite import fit_model
from pokeplan.dataset import RULES, Dataset
from pokeplan.errors import PokeplanError
from pokeplan.explore import ExploreConfig, SafeZone, explore
from pokeplan.model import ModelConfig, default_models_dir
from pokeplan.objects import load_object
from helpers import one_line_error

SPEC = load_object("box_uniform")
FAST = dict(max_epochs=60, patience=15)  # the tests' refits: a few tenths of a second each


@pytest.fixture(scope="module")
def random_data(tmp_path_factory):
    """150 real random pushes of the uniform box."""
    path = tmp_path_factory.mktemp("active_random") / "r.sqlite"
    explore(SPEC, 150, path, seed=4, workers=1)
    with Dataset.open(path) as ds:
        return path, ds.arrays()


@pytest.fixture(scope="module")
def ensemble(random_data):
    """A real 3-network ensemble trained on the 150 pushes."""
    _, a = random_data
    return fit_model(a["features"], a["displacement"], "ensemble", SPEC, ModelConfig(**FAST), seed=0,
                     members=3).model


@pytest.fixture(scope="module")
def active_run(tmp_path_factory):
    """135 pushes: 50 random, the first fit, a background refit started at 90 and swapped in at 130."""
    path = tmp_path_factory.mktemp("active_run") / "a.sqlite"
    opts = ActiveOptions("residual", initial=50, refit_every=40, members=3, **FAST)
    summary = explore(SPEC, 135, path, seed=0, workers=1, active=opts)
    return path, summary


def _chooser(model, data, **options):
    opts = ActiveOptions(model, **options)
    return ActiveChooser(SPEC, ExploreConfig(), opts, resolve_model(opts, SPEC), 0, data["features"],
                         data["displacement"])


def _criterion(model, features, targets):
    """The criterion computed from scratch: sum_c spread_c / std_c(targets)."""
    _, spread = model.predict_with_uncertainty(features)
    return (spread / targets.std(axis=0)).sum(axis=1)


def test_the_chooser_picks_the_largest_disagreement_then_avoids_its_neighbourhood(ensemble, random_data):
    _, a = random_data
    chooser = _chooser(ensemble, a)
    bounds, pose = ExploreConfig().bounds, np.array([0.02, -0.01, 0.4])  # inside the safe zone
    cand = bounds.sample(np.random.default_rng(5), 32)  # what the chooser draws from the same generator
    crit = _criterion(ensemble, SPEC.features(cand), a["displacement"])
    assert np.ptp(crit) > 0.1 * crit.max()  # the members really disagree more on some pushes
    control, rule = chooser(np.random.default_rng(5), pose)
    best = int(np.argmax(crit))
    assert rule == "active" and np.array_equal(control, cand[best])

    # a near copy of the best push scores next to it without the penalty, and near zero with it
    twin = cand.copy()
    twin[0] = cand[best] + [1e-3, 0.0, 1e-4]
    f = SPEC.features(twin)
    raw = _criterion(ensemble, f, a["displacement"])
    assert np.argsort(raw)[-2:].tolist() in ([0, best], [best, 0])
    score = chooser.score(f)
    x = chooser.normalise(f)
    assert np.allclose(score, raw * local_penalty(x, chooser.normalise(SPEC.features(cand[best][None])), 0.1))
    assert score[0] < 0.01 * raw[0] and score[best] < 0.01 * raw[best]
    control2, _ = chooser(np.random.default_rng(5), pose)  # the same candidates again
    second = int(np.flatnonzero((cand == control2).all(axis=1))[0])
    assert second != best and second == int(np.argmax(crit * local_penalty(
        chooser.normalise(SPEC.features(cand)), chooser.normalise(SPEC.features(cand[best][None])), 0.1)))
    assert np.linalg.norm(chooser.normalise(SPEC.features(cand[[second]])) -
                          chooser.normalise(SPEC.features(cand[[best]]))) > 0.1


def test_outside_the_safe_zone_every_candidate_points_home(ensemble, random_data):
    _, a = random_data
    chooser, zone = _chooser(ensemble, a, candidates=16), SafeZone()
    pose = np.array([0.16, 0.05, -2.0])
    cand = chooser._homing_candidates(np.random.default_rng(1), pose)
    assert cand.shape == (16, 3) and zone.points_home(SPEC, pose, cand).all()
    control, rule = chooser(np.random.default_rng(1), pose)
    assert rule == "active_homing" and any(np.array_equal(control, c) for c in cand)


def test_active_exploration_keeps_the_safe_zone_and_records_its_rules(active_run):
    path, s = active_run
    assert s.status == "complete" and s.written == 135 and s.total_in_file == 135
    assert s.refits == 2 and s.refit_wait_seconds > 0  # the first fit at 50, the refit swapped in at 130
    with Dataset.open(path) as ds:
        a, counts = ds.arrays(), ds.rule_counts()
        config = json.loads(sqlite3.connect(path).execute("SELECT config FROM runs").fetchone()[0])
    assert len(a["rule"]) == 135
    assert set(a["rule"][:50]) <= {"random", "homing"} and set(a["rule"][50:]) <= {"active", "active_homing"}
    assert sum(counts.values()) == 135 and counts == {r: n for r, n in s.rules.items() if n}
    assert config["active"]["model"] == "residual" and config["active"]["refit_every"] == 40
    zone = SafeZone()
    outside = np.hypot(*a["pose_before"][:, :2].T) > zone.safe_radius
    assert outside.any() and (~outside).any()
    assert np.array_equal(a["homing"], outside)  # the zone restricted exactly the pushes made outside it
    assert np.array_equal(np.char.endswith(a["rule"], "homing"), outside)
    for pose, s_, f in zip(a["pose_before"][outside], a["s"][outside], a["features"][outside]):
        assert zone.points_home(SPEC, pose, np.array([[s_, f[3], f[4]]]))[0]


def test_the_same_seed_gives_the_same_active_samples(tmp_path):
    opts = ActiveOptions("ensemble", initial=50, refit_every=10, members=2, **FAST)  # swaps at 70
    runs = []
    for name in ("a", "b"):
        s = explore(SPEC, 75, tmp_path / f"{name}.sqlite", seed=11, workers=1, active=opts)
        assert s.refits == 2
        with Dataset.open(tmp_path / f"{name}.sqlite") as ds:
            runs.append(ds.arrays())
    for key in ("features", "displacement", "rule", "pose_after"):
        assert np.array_equal(runs[0][key], runs[1][key]), key
    assert (runs[0]["rule"][50:] != "random").all()


def test_resume_fits_on_the_file_and_continues_actively(active_run, tmp_path):
    path = tmp_path / "a.sqlite"
    shutil.copyfile(active_run[0], path)
    opts = ActiveOptions("residual", initial=50, refit_every=40, members=3, **FAST)
    s = explore(SPEC, 150, path, seed=0, workers=1, active=opts)  # the same call, asking for more
    assert s.run_id == 2 and s.written == 15 and s.total_in_file == 150
    assert s.refits == 1 and sum(s.rules[r] for r in ("active", "active_homing")) == 15
    with Dataset.open(path) as ds:
        a = ds.arrays()
        assert [r["samples"] for r in ds.runs()] == [135, 15]
    with Dataset.open(active_run[0]) as ds:
        assert np.array_equal(ds.arrays()["features"], a["features"][:135])
    assert set(a["rule"][135:]) <= {"active", "active_homing"}
    # the file already holds what is asked: nothing to do
    assert explore(SPEC, 150, path, seed=0, workers=1, active=opts).run_id is None


def test_the_cli_explores_actively_in_another_world_and_resumes(tmp_path):
    world = f"{Path(__file__).with_name('kinematic_world.py')}:make_world"  # the World protocol, not PyBullet
    out = tmp_path / "k.sqlite"
    args = ["explore", "--world", world, "--active", "ensemble", "--ensemble", "2", "--refit-every", "5", "--out",
            str(out)]
    res = CliRunner().invoke(main, [*args, "--samples", "60", "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout.splitlines()[-1])
    assert s["written"] == 60 and s["refits"] == 2 and s["refit_wait_seconds"] > 0  # fitted at 50, swapped at 60
    assert s["rules"]["active"] + s["rules"]["active_homing"] == 10 and s["active"]["members"] == 2
    res = CliRunner().invoke(main, [*args, "--samples", "66"])
    assert res.exit_code == 0, res.output
    # the resume fits on the file's 60 first; its background refit (at 65) is not swapped in by 66
    assert "rules: active " in res.stdout and "1 fit put to use (--active ensemble), the world waited" in res.stdout
    with Dataset.open(out) as ds:
        assert len(ds) == 66 and set(ds.arrays()["rule"][50:]) <= {"active", "active_homing"}


# --- version-1 files -----------------------------------------------------------------------------
V1_SAMPLES = ("run_id INTEGER, worker INTEGER, seq INTEGER, object_id TEXT, seed INTEGER, timestamp REAL, s REAL, "
              "x_p REAL, y_p REAL, alpha_p REAL, beta_p REAL, d_p REAL, dx REAL, dy REAL, dgamma REAL, "
              "x0 REAL, y0 REAL, theta0 REAL, x1 REAL, y1 REAL, theta1 REAL, homing INTEGER")


def _write_v1(path, a, n=60):
    """A version-1 dataset (pokeplan 0.1's layout, written by hand) holding the first n samples of ``a``."""
    con = sqlite3.connect(path)
    with con:
        con.execute("CREATE TABLE schema (version INTEGER NOT NULL)")
        con.execute("INSERT INTO schema VALUES (1)")
        con.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
        con.executemany("INSERT INTO meta VALUES (?, ?)", [
            ("object_name", SPEC.name), ("object_spec", json.dumps(SPEC.to_dict())),
            ("created_utc", "2025-01-01T00:00:00Z"), ("pokeplan_version", "0.1.0")])
        con.execute("CREATE TABLE runs (id INTEGER PRIMARY KEY, seed INTEGER, workers INTEGER, requested INTEGER, "
                    "started_utc TEXT, config TEXT, finished_utc TEXT, status TEXT)")
        con.execute("INSERT INTO runs VALUES (1, 4, 1, ?, '2025-01-01T00:00:00Z', '{}', '2025-01-01T00:00:01Z', "
                    "'complete')", (n,))
        con.execute(f"CREATE TABLE samples (id INTEGER PRIMARY KEY, {V1_SAMPLES})")
        for i in range(n):
            row = (i, float(a["s"][i]), *map(float, a["features"][i]), *map(float, a["displacement"][i]),
                   *map(float, a["pose_before"][i]), *map(float, a["pose_after"][i]), int(a["homing"][i]))
            con.execute(f"INSERT INTO samples VALUES (NULL, 1, 0, ?, 'box_uniform', 4, 0.0, {', '.join('?' * 16)})", row)
    con.close()


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_version_1_file_reads_with_derived_rules_and_migrates_when_resumed(random_data, tmp_path):
    _, a = random_data
    path = tmp_path / "v1.sqlite"
    _write_v1(path, a)
    before = _sha(path)
    with Dataset.open(path) as ds:
        assert ds.version == 1
        old = ds.arrays()
        counts = ds.rule_counts()
        ds.to_csv(tmp_path / "v1.csv")
    expected = np.where(a["homing"][:60], "homing", "random")
    assert np.array_equal(old["rule"], expected) and counts["homing"] == int(a["homing"][:60].sum()) > 0
    assert (tmp_path / "v1.csv").read_text().splitlines()[0].endswith(",homing,rule")
    res = CliRunner().invoke(main, ["dataset", "info", str(path), "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["rules"] == counts
    assert _sha(path) == before  # reading never changes it
    # a resume with nothing to add leaves it a version-1 file (an older pokeplan still reads it)
    assert explore(SPEC, 60, path, seed=0, workers=1).status == "complete"
    with Dataset.open(path) as ds:
        assert ds.version == 1 and len(ds) == 60

    s = explore(SPEC, 70, path, seed=0, workers=1,
                active=ActiveOptions("ensemble", refit_every=1000, members=2, **FAST))
    assert s.written == 10 and s.refits == 1  # fitted on the 60 old samples before its first push
    con = sqlite3.connect(path)
    assert con.execute("SELECT version FROM schema").fetchone()[0] == 2
    assert [r[1] for r in con.execute("PRAGMA table_info(samples)")][-2:] == ["homing", "rule"]
    con.close()
    with Dataset.open(path) as ds:
        new = ds.arrays()
        assert ds.version == 2 and len(ds) == 70
    for key in ("features", "displacement", "pose_before", "homing", "rule"):
        assert np.array_equal(new[key][:60], old[key]), key
    assert set(new["rule"][60:]) <= {"active", "active_homing"}


@pytest.mark.parametrize("damage", [
    "CREATE TRIGGER t BEFORE INSERT ON samples BEGIN SELECT RAISE(ABORT, 'no'); END",
    "ALTER TABLE samples ADD COLUMN colour TEXT",
    "ALTER TABLE samples ADD COLUMN rule TEXT",  # a version-1 file with version 2's column: not pokeplan's
])
def test_a_version_1_file_that_fails_a_check_is_not_migrated(random_data, tmp_path, damage):
    path = tmp_path / "v1.sqlite"
    _write_v1(path, random_data[1], n=20)
    con = sqlite3.connect(path)
    con.execute(damage)
    con.commit()
    con.close()
    before = _sha(path)
    with pytest.raises(PokeplanError, match="refusing to write"):
        explore(SPEC, 30, path, workers=1)
    assert _sha(path) == before
    with Dataset.open(path) as ds:
        assert ds.version == 1 and len(ds) == 20


def test_a_rule_that_is_not_a_rule_is_named(random_data, tmp_path):
    path = tmp_path / "d.sqlite"
    shutil.copyfile(random_data[0], path)
    con = sqlite3.connect(path)
    con.execute("UPDATE samples SET rule = 'guess' WHERE id = 7")
    con.commit()
    con.close()
    with Dataset.open(path) as ds, pytest.raises(PokeplanError, match="sample 7 has 'guess' in column rule"):
        ds.arrays()
    assert set(RULES) == {"random", "homing", "active", "active_homing"}


# --- one-line errors -----------------------------------------------------------------------------
@pytest.mark.parametrize("args,msg", [
    (["--active", "ensemble", "--workers", "2"], "--workers must be 1 with active exploration"),
    (["--active", str(default_models_dir() / "box_uniform.safetensors")], "has 1 network"),
    (["--active", "box_uniform"], "has 1 network"),
    (["--active", "nosuch"], "--active must be ensemble or residual"),
    (["--active", "residual", "--initial", "10"], "--initial must be at least 50"),
    (["--active", "residual", "--ensemble", "1"], "--ensemble must be at least 2"),
    (["--active", "residual", "--candidates", "0"], "--candidates must be at least 1"),
    (["--candidates", "8"], "--candidates is a setting of active exploration: give --active too"),
    (["--active", "box_uniform", "--ensemble", "3"], "--ensemble applies to --active ensemble or residual"),
])
def test_bad_active_arguments_are_one_line_and_touch_nothing(tmp_path, args, msg):
    out = tmp_path / "d.sqlite"
    res = CliRunner().invoke(main, ["explore", "--samples", "60", "--out", str(out), *args])
    assert msg in one_line_error(res, 2)
    assert list(tmp_path.iterdir()) == []


def test_a_model_of_another_object_is_refused(tmp_path, ensemble):
    with pytest.raises(PokeplanError, match="trained for 'box_uniform', not for 'triangle'"):
        explore(load_object("triangle"), 60, tmp_path / "t.sqlite", workers=1, active=ActiveOptions(ensemble))
    assert not (tmp_path / "t.sqlite").exists()
