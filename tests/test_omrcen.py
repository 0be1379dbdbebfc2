"""The Omrčen et al. baseline: retina, Levenberg-Marquardt network, inverse problem, policy."""

import math

import numpy as np
import pytest

from pokeplan import se2
from pokeplan.errors import DatasetError, InvalidArgument, PokeplanError
from pokeplan.model import ModelError, default_models_dir
from pokeplan.objects import Contour, load_object
from pokeplan.omrcen import (OmrcenNetwork, OmrcenPolicy, RetinaConfig, as_image, direction_errors, fit,
                             load_training_set, predicted_outputs, retina_coordinates, retina_from_features,
                             retina_images, solve_inverse, train_lm, velocity_targets)
from pokeplan.omrcen.training import normalise, output_scale, split_per_object


# --- data: real PyBullet exploration of two objects (a few seconds) ----------------------------------------
@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    from pokeplan.explore import explore

    root = tmp_path_factory.mktemp("omrcen")
    paths = []
    for name, n in (("box_uniform", 200), ("hexagon", 120)):
        path = root / f"{name}.sqlite"
        explore(load_object(name), n, path, seed=3, workers=1)
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def training_set(datasets):
    return load_training_set(datasets)


@pytest.fixture(scope="module")
def trained(training_set):
    net, res = fit(training_set, seed=0)
    return net, res


# --- retina ------------------------------------------------------------------------------------------------
def test_retina_puts_the_push_point_at_the_fixed_retina_point():
    cfg = RetinaConfig()
    box = load_object("box_uniform")  # 10 x 6 cm
    contact, angle = np.array([-0.05, 0.0]), 0.0  # middle of the -x face, pushing along +x
    assert np.allclose(retina_coordinates(contact, contact, angle, cfg), [[cfg.contact_col, cfg.contact_row]])
    img = as_image(retina_images(box.contour, contact[None], [angle], cfg)[0], cfg)
    col0 = int(cfg.contact_col)
    assert np.all(img[:, :col0] == 0.0)  # nothing behind the contact
    assert img[7, col0] == 1.0 and img[7, col0 + 9] == 1.0 and img[7, col0 + 10] == 0.0  # 10 cm ahead
    assert np.allclose(img, img[::-1])  # the push line is the middle row: symmetric about it
    assert img.sum() * cfg.pixel ** 2 == pytest.approx(box.contour.area, rel=1e-6)
    # a general push on a general polygon: the contact and a point 5 cm ahead land where they should
    tri = load_object("triangle")
    f = tri.features([[0.37, 0.3, 0.03]])[0]
    phi = f[2] + f[3]
    ahead = f[:2] + 0.05 * np.array([math.cos(phi), math.sin(phi)])
    rc = retina_coordinates(np.stack([f[:2], ahead]), f[:2], phi, cfg)
    assert np.allclose(rc, [[cfg.contact_col, cfg.contact_row], [cfg.contact_col + 5.0, cfg.contact_row]])


def test_retina_is_invariant_to_where_the_object_and_push_are():
    """Moving and turning the footprint together with the push leaves the image as it is."""
    cfg = RetinaConfig()
    spec = load_object("pentagon_biased")
    f = spec.features([[0.12, -0.2, 0.03], [0.61, 0.4, 0.02]])
    base = retina_from_features(spec.contour, f, cfg)
    pose = np.array([0.013, -0.021, 1.1])
    moved = Contour(se2.transform_points(pose, spec.contour.vertices))
    contacts = se2.transform_points(pose, f[:, :2])
    img = retina_images(moved, contacts, f[:, 2] + f[:, 3] + pose[2], cfg)
    assert np.allclose(img, base, atol=1e-5)
    # vectorised over pushes = one push at a time
    single = np.concatenate([retina_from_features(spec.contour, f[i:i + 1], cfg) for i in range(len(f))])
    assert np.allclose(single, base)
    assert base.shape == (2, 300) and base.min() >= 0.0 and base.max() <= 1.0


def test_velocity_targets_are_the_displacement_per_meter_in_the_push_frame():
    f = np.array([[0.0, -0.03, math.pi / 2, 0.0, 0.02]])  # pushing along +y of the object
    d = np.array([[0.001, 0.016, 0.1]])
    assert np.allclose(velocity_targets(f, d), [[0.8, -0.05, 5.0]])


# --- network, training -------------------------------------------------------------------------------------
def test_training_set_pools_several_objects(training_set, datasets):
    assert training_set.counts() == {"box_uniform": 200, "hexagon": 120}
    assert set(training_set.specs) == {"box_uniform", "hexagon"}
    assert training_set.images.shape == (320, 300)
    assert [s["object"] for s in training_set.sources] == ["box_uniform", "hexagon"]
    with pytest.raises(InvalidArgument):
        load_training_set([])
    with pytest.raises(DatasetError, match="does not exist"):
        load_training_set([datasets[0].parent / "missing.sqlite"])


def test_levenberg_marquardt_lowers_the_error(training_set):
    ts = training_set.subset(np.arange(0, 320, 4))  # 80 instances: 240 residuals < 3043 weights (dual step)
    scale = output_scale(ts.targets)
    net0 = OmrcenNetwork.initial(ts.retina, scale, seed=1)
    target = normalise(ts.targets, scale)
    net, res = train_lm(net0, ts.images, target, max_epochs=15)
    first, last = res.history[0]["mse"], res.history[-1]["mse"]
    assert last < 0.3 * first
    assert all(b["mse"] <= a["mse"] for a, b in zip(res.history, res.history[1:]))  # LM accepts only descents
    assert np.mean((net.forward(ts.images) - target) ** 2) == pytest.approx(res.train_mse)
    assert res.active_inputs < 300  # constant pixels (behind the contact) were left out
    assert np.all(net.w1[:, ts.images.min(0) == ts.images.max(0)] == 0.0)


def test_fit_predicts_directions_better_than_the_push_direction(trained, training_set):
    net, res = trained
    assert res.stop_reason in ("validation", "max_epochs", "mu_max", "min_grad")
    err = direction_errors(net, training_set)
    along_push = np.abs(np.arctan2(training_set.targets[:, 1], training_set.targets[:, 0]))
    assert err.mean() < along_push.mean()
    assert net.meta["objects"] == ["box_uniform", "hexagon"]


def test_save_and_load(trained, tmp_path, training_set):
    net, _ = trained
    path = net.save(tmp_path / "om.safetensors")
    back = OmrcenNetwork.load(path)
    assert np.array_equal(back.forward(training_set.images[:5]), net.forward(training_set.images[:5]))
    assert back.retina == net.retina and back.meta["objects"] == net.meta["objects"]
    with pytest.raises(ModelError, match="not an Omrčen model"):
        OmrcenNetwork.load(default_models_dir() / "box_uniform.safetensors")
    bad = tmp_path / "cut.safetensors"
    bad.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ModelError, match="not a readable model file"):
        OmrcenNetwork.load(bad)
    with pytest.raises(ModelError, match="does not exist"):
        OmrcenNetwork.load(tmp_path / "none.safetensors")


# --- inverse problem ---------------------------------------------------------------------------------------
def test_inverse_problem_recovers_a_push_for_a_requested_direction(trained):
    net, _ = trained
    spec = load_object("box_uniform")
    for ang in (0.0, 2.0, -2.6):
        want = np.array([math.cos(ang), math.sin(ang), 0.0])
        sol = solve_inverse(net, spec, want)
        assert abs(sol.beta) < 0.5 and 0.0 <= sol.s < 1.0
        # the prediction at the returned push, recomputed from the features, points where asked
        f = spec.features([[sol.s, sol.beta, 0.03]])
        got = net.predict(spec, f)[0]
        assert abs(math.remainder(math.atan2(got[1], got[0]) - ang, 2 * math.pi)) < 0.05
        assert sol.direction_error < 0.05
        # refinement never makes the grid's best worse
        grid_only = solve_inverse(net, spec, want, refine=False)
        assert sol.error <= grid_only.error + 1e-12
    turn = solve_inverse(net, spec, (0.0, 0.0, 1.0), (0.5, 0.5, 1.0))
    assert predicted_outputs(net, spec, [turn.s], [turn.beta])[0, 2] > 0.3
    with pytest.raises(InvalidArgument, match="zero"):
        solve_inverse(net, spec, (0.0, 0.0, 0.0))


# --- the policy in PyBullet --------------------------------------------------------------------------------
def test_policy_moves_an_object_towards_a_goal_in_pybullet(trained):
    from pokeplan.policies import run_policy
    from pokeplan.worlds import PushWorld

    net, _ = trained
    goal = np.array([0.16, -0.1, 0.0])
    policy = OmrcenPolicy("box_uniform", "reposition", model=net)
    assert policy.name == "omrcen"
    with PushWorld(load_object("box_uniform"), start_pose=(0.0, 0.0, 0.7)) as world:
        rec = run_policy(policy, world.observe, world.execute, goal,
                         lambda p: math.hypot(p[0] - goal[0], p[1] - goal[1]) <= 0.03, max_pushes=15)
    start_dist = math.hypot(*goal[:2])
    assert rec.success, (rec.reason, rec.final_pose)
    assert math.hypot(*(rec.final_pose[:2] - goal[:2])) < start_dist / 5
    assert all(0.01 <= s.push.distance <= policy.step + 1e-12 for s in rec.steps)


def test_policy_errors(trained):
    net, _ = trained
    with pytest.raises(PokeplanError, match="unknown task"):
        OmrcenPolicy("box_uniform", "dance", model=net)
    with pytest.raises(InvalidArgument):
        OmrcenPolicy("box_uniform", model=net).push_in_direction((0, 0, 0), (0.0, 0.0))


def test_split_per_object_keeps_every_object(training_set):
    a, b = split_per_object(training_set, 0.25, seed=5)
    assert len(np.intersect1d(a, b)) == 0 and len(a) + len(b) == len(training_set)
    assert set(training_set.objects[a]) == {"box_uniform", "hexagon"}


def test_policy_pushes_an_object_over_the_table_edge(trained):
    """The paper's section V: push the object to the rim until it overhangs (a table with edges)."""
    goal_mod = pytest.importorskip("pokeplan.search.goal")
    from pokeplan.policies import run_policy
    from pokeplan.worlds.pybullet import table_edge_world

    net, _ = trained
    spec = load_object("box_uniform")
    goal = goal_mod.OverhangGoal.for_object(spec, "+x", 0.03, (-0.5, 0.5, -0.4, 0.4), 0.02, along=0.05)
    policy = OmrcenPolicy(spec, "reposition", model=net, overhang=goal)
    world = table_edge_world(spec)
    try:
        world.reset((0.3, 0.05, 2.0))
        rec = run_policy(policy, world.observe, world.execute, np.asarray(goal.pose),
                         lambda p: bool(goal.contains(np.asarray(p)[None])[0]), max_pushes=20)
    finally:
        world.close()
    assert rec.success, (rec.reason, rec.final_pose, goal.overhangs(rec.final_pose[None]))
    assert goal.com_inside(rec.final_pose[None])[0] >= 0.02


def test_cli_runs_the_omrcen_policy_to_a_location_and_over_the_edge():
    import json

    from click.testing import CliRunner

    from pokeplan.cli import main

    for args in (["--goal", "0.2,0.1,0"], ["--overhang", "+x,0.03"]):
        res = CliRunner().invoke(main, ["run", *args, "--policy", "omrcen", "--no-adapt", "--json"])
        assert res.exit_code == 0, res.output
        assert json.loads(res.output)["success"]
