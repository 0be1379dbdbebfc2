"""Safe-zone exploration in a real PyBullet world, written to a real SQLite file."""

import math

import numpy as np
import pytest

from pokeplan.dataset import Dataset
from pokeplan.errors import ExplorationStopped, PokeplanError
from pokeplan.explore import ExploreConfig, SafeZone, explore, sample_push
from pokeplan.objects import PushBounds, load_object


def test_inside_the_safe_zone_pushes_are_unrestricted(rng):
    spec = load_object("box_uniform")
    zone = SafeZone()
    out = [sample_push(rng, spec, np.array([0.05, 0.0, 0.3]), PushBounds(), zone) for _ in range(300)]
    assert not any(h for _, h in out)
    home = zone.points_home(spec, np.array([0.05, 0.0, 0.3]), np.array([c for c, _ in out]))
    assert 0.05 < home.mean() < 0.6  # unrestricted pushes go every way, some of them home


@pytest.mark.parametrize("pose", [(0.2, 0.0, 0.0), (-0.1, 0.15, 2.0), (0.0, -0.2, -1.2)])
def test_outside_the_safe_zone_every_push_points_home(rng, pose):
    spec = load_object("pentagon_biased")
    zone = SafeZone(safe_radius=0.1, emergency_radius=0.3, return_cone=math.pi / 4)
    pose = np.array(pose)
    for _ in range(200):
        control, homing = sample_push(rng, spec, pose, PushBounds(), zone)
        assert homing
        st = spec.stroke(pose, control[None], 0.01, 0.005)
        home = -pose[:2] / np.linalg.norm(pose[:2])
        assert st.direction[0] @ home >= math.cos(math.pi / 4) - 1e-12


def test_zone_validation():
    with pytest.raises(PokeplanError):
        SafeZone(safe_radius=0.3, emergency_radius=0.2)


def test_short_exploration_is_plausible(tmp_path):
    spec = load_object("box_uniform")
    s = explore(spec, 40, tmp_path / "d.sqlite", seed=3)
    assert s.status == "complete" and s.written == 40 and s.total_in_file == 40
    with Dataset.open(tmp_path / "d.sqlite") as ds:
        assert len(ds) == 40 and ds.spec.name == "box_uniform"
        a = ds.arrays()
    f, d = a["features"], a["displacement"]
    bounds = PushBounds()
    assert np.all(np.abs(f[:, 3]) < bounds.beta_max)
    assert np.all((f[:, 4] >= bounds.d_min) & (f[:, 4] <= bounds.d_max))
    moved = np.hypot(d[:, 0], d[:, 1])
    # the object never moves farther than the pusher travels (plus a little sliding)
    assert np.all(moved <= f[:, 4] + 0.01)
    assert moved.mean() > 0.01
    # the object moves roughly along the push direction (positive projection)
    u = np.column_stack([np.cos(f[:, 2] + f[:, 3]), np.sin(f[:, 2] + f[:, 3])])
    assert np.mean(np.sum(u * d[:, :2], axis=1) > 0) > 0.9
    # consecutive samples chain: each push starts where the previous ended
    assert np.allclose(a["pose_before"][1:], a["pose_after"][:-1])
    # random exploration's rules: "homing" exactly where the safe zone restricted the push
    assert np.array_equal(a["rule"], np.where(a["homing"], "homing", "random"))


def test_same_seed_same_samples(tmp_path):
    spec = load_object("triangle")
    arrays = []
    for name in ("a.sqlite", "b.sqlite"):
        explore(spec, 15, tmp_path / name, seed=7)
        with Dataset.open(tmp_path / name) as ds:
            arrays.append(ds.arrays())
    assert np.array_equal(arrays[0]["features"], arrays[1]["features"])
    assert np.array_equal(arrays[0]["displacement"], arrays[1]["displacement"])
    explore(spec, 15, tmp_path / "c.sqlite", seed=8)
    with Dataset.open(tmp_path / "c.sqlite") as ds:
        assert not np.array_equal(ds.arrays()["features"], arrays[0]["features"])


def test_resume_appends_new_pushes(tmp_path):
    spec = load_object("box_uniform")
    path = tmp_path / "d.sqlite"
    explore(spec, 10, path, seed=0)
    s = explore(spec, 22, path, seed=0)  # samples is the total to reach: 12 more
    assert s.run_id == 2 and s.written == 12 and s.total_in_file == 22
    with Dataset.open(path) as ds:
        a = ds.arrays()
        assert ds.num_runs() == 2
    # the resumed run explores new pushes, not a replay of the first run
    assert not np.allclose(a["features"][:10], a["features"][10:20])


def test_other_object_cannot_append(tmp_path):
    path = tmp_path / "d.sqlite"
    explore(load_object("box_uniform"), 5, path)
    with pytest.raises(PokeplanError, match="holds object 'box_uniform'"):
        explore(load_object("box_biased"), 5, path)
    with Dataset.open(path) as ds:
        assert len(ds) == 5


def test_emergency_radius_stops_cleanly(tmp_path):
    zone = SafeZone(safe_radius=0.005, emergency_radius=0.02)
    cfg = ExploreConfig(zone=zone)
    with pytest.raises(ExplorationStopped, match="emergency radius") as info:
        explore(load_object("box_uniform"), 500, tmp_path / "d.sqlite", config=cfg)
    kept = info.value.summary.written
    assert 0 < kept < 500
    with Dataset.open(tmp_path / "d.sqlite") as ds:
        assert len(ds) == kept
        a = ds.arrays()
    # every recorded push started inside the emergency radius
    assert np.all(np.hypot(*a["pose_before"][:, :2].T) <= 0.02)


def test_two_workers(tmp_path):
    s = explore(load_object("box_uniform"), 30, tmp_path / "d.sqlite", seed=1, workers=2)
    assert s.written == 30
    with Dataset.open(tmp_path / "d.sqlite") as ds:
        a = ds.arrays()
    assert sorted(np.bincount(a["worker"])) == [15, 15]


def test_bad_counts(tmp_path):
    with pytest.raises(PokeplanError):
        explore(load_object("box_uniform"), 0, tmp_path / "d.sqlite")
    with pytest.raises(PokeplanError):
        explore(load_object("box_uniform"), 5, tmp_path / "d.sqlite", workers=0)
