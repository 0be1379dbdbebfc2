"""The Hermans et al. baseline: shape features, chi-squared kernels, controllers, the closed-loop
PyBullet push, the SVR model file, the policy and the contact prior (real PyBullet throughout)."""

import math

import numpy as np
import pytest

from pokeplan import se2
from pokeplan.errors import InvalidArgument, InvalidArgumentType
from pokeplan.hermans import (CentroidAlignmentController, HermansModel, HermansPolicy, RotatePushController,
                              centroid_alignment_velocity, chi2_distance, contact_weights, exp_chi2_kernel,
                              hermans_kernel, push_stability_score, rotate_push_velocity, rotate_trial,
                              shape_features, straight_trial)
from pokeplan.hermans.features import GLOBAL_DIM, LOCAL_DIM, mirror_global, mirror_local
from pokeplan.hermans.learner import STRAIGHT, ScoreRegressor, log_score
from pokeplan.hermans.policy import StabilityPrior
from pokeplan.model import ModelError, default_models_dir
from pokeplan.objects import Contour, load_object
from pokeplan.policies import run_policy
from pokeplan.worlds import PushWorld
from pokeplan.worlds.base import ControlledPushing, ControlledPushResult

SQUARE = Contour([[-0.04, -0.04], [0.04, -0.04], [0.04, 0.04], [-0.04, 0.04]])  # 8 cm square
EDGE_MIDDLES = np.array([0.125, 0.375, 0.625, 0.875])  # s of the four edge middles (perimeter 0.32 m)


# --- features ----------------------------------------------------------------------------------
def test_square_features_have_96_binarised_bins_each_part_summing_to_one():
    f = shape_features(SQUARE, np.linspace(0, 1, 37, endpoint=False))
    assert f.shape == (37, 96) and LOCAL_DIM == 36 and GLOBAL_DIM == 60
    for part in (f[:, :36], f[:, 36:]):
        assert np.allclose(part.sum(axis=1), 1.0)
        for row in part:  # binarised: every occupied bin holds 1 / (number of occupied bins)
            nz = row[row > 0]
            assert np.allclose(nz, 1.0 / len(nz))


def test_square_edge_middle_local_histogram_is_the_expected_u_and_mirror_symmetric():
    f = shape_features(SQUARE, EDGE_MIDDLES)
    local = f[0, :36].reshape(6, 6) > 0  # rows: x bins (towards the centre), columns: y bins
    # the contact's own edge lies at x = 0 (the third x bin, all six y bins); the two sides run
    # at y = -+0.04 (first and last y bins) up to the x range's end (x bins 3..5): 12 bins
    expected = np.zeros((6, 6), bool)
    expected[2, :] = True
    expected[2:, 0] = expected[2:, 5] = True
    assert np.array_equal(local, expected)
    assert np.allclose(f[0, :36][local.ravel()], 1 / 12)
    for row in f:  # the contact frame's y -> -y mirror maps each edge middle onto itself
        assert np.array_equal(row[:36], mirror_local(row[:36]))
        assert np.array_equal(row[36:], mirror_global(row[36:]))
    # the square's four-fold symmetry: every edge middle sees the same shape
    assert np.array_equal(f[0], f[1]) and np.array_equal(f[0], f[2]) and np.array_equal(f[0], f[3])
    glob = f[0, 36:].reshape(12, 5) > 0
    assert glob[3].any() and glob[9].any()  # the contact's edge lies at +-90 degrees: angle bins 3 and 9
    assert not glob[4:9].any()  # nothing behind the contact (convex)


def test_features_are_rotation_invariant_and_vectorised():
    c = math.cos(0.7), math.sin(0.7)
    turned = Contour([[c[0] * x - c[1] * y, c[1] * x + c[0] * y] for x, y in SQUARE.vertices])
    s = np.array([0.03, 0.2, 0.51, 0.77])
    assert np.allclose(shape_features(turned, s), shape_features(SQUARE, s))  # same first vertex, turned
    one_by_one = np.vstack([shape_features(SQUARE, [v]) for v in s])
    assert np.array_equal(shape_features(SQUARE, s), one_by_one)
    box = load_object("box_uniform")
    f = shape_features(box, [0.1, 0.6])  # half a perimeter apart: the box's point symmetry
    assert np.array_equal(f[0], f[1])


def test_features_refuse_bad_input():
    with pytest.raises(InvalidArgument):
        shape_features(SQUARE, [0.1, float("nan")])
    with pytest.raises(InvalidArgumentType):
        shape_features("not a spec", [0.1])


# --- kernels -----------------------------------------------------------------------------------
def test_chi2_kernel_values():
    a = np.array([[0.5, 0.5, 0.0]])
    b = np.array([[0.0, 0.5, 0.5], [0.5, 0.5, 0.0]])
    d = chi2_distance(a, b)
    assert np.allclose(d, [[0.25 / 0.5 + 0 + 0.25 / 0.5, 0.0]])  # empty bins in both contribute 0
    assert np.allclose(exp_chi2_kernel(a, b, 2.0), np.exp(-2.0 * d))
    z = np.random.default_rng(0).random((3, 96))
    k = hermans_kernel(z, z, 2.5, 2.0)
    assert np.allclose(np.diag(k), 1.0) and np.allclose(k, k.T)
    expected = 0.3 * np.exp(-2.5 * chi2_distance(z[:, :36], z[:, :36])) + 0.7 * np.exp(
        -2.0 * chi2_distance(z[:, 36:], z[:, 36:]))
    assert np.allclose(k, expected)
    with pytest.raises(InvalidArgument):
        chi2_distance(-a, b)


@pytest.mark.parametrize("binary", [False, True])
def test_chi2_kernels_are_positive_semidefinite_on_random_histograms(binary):
    rng = np.random.default_rng(1)
    h = rng.random((80, 96)) * (rng.random((80, 96)) < 0.3)
    if binary:
        h = (h > 0).astype(float)
    h[:, :36] /= np.maximum(h[:, :36].sum(axis=1, keepdims=True), 1e-12)
    h[:, 36:] /= np.maximum(h[:, 36:].sum(axis=1, keepdims=True), 1e-12)
    for k in (exp_chi2_kernel(h, h, 0.05), exp_chi2_kernel(h, h, 2.5), hermans_kernel(h, h, 0.05, 2.5),
              hermans_kernel(h, h, 2.5, 2.0)):
        assert np.allclose(k, k.T)
        assert np.linalg.eigvalsh(k).min() > -1e-9


# --- controllers and scores --------------------------------------------------------------------
def test_centroid_alignment_pushes_towards_the_goal_and_onto_the_line():
    pose, goal = np.array([0.0, 0.0, 0.3]), np.array([0.3, 0.0])
    on_line = centroid_alignment_velocity(pose, [-0.05, 0.0], goal)
    assert np.allclose(on_line, [0.1 * 0.3, 0.0])  # sigma_gc * e_g
    off = centroid_alignment_velocity(pose, [-0.05, 0.02], goal)
    assert np.allclose(off, [0.03, -0.2 * 0.02])  # + sigma_c * (perpendicular back to the line)
    far = centroid_alignment_velocity(pose, [-0.05, 0.0], [3.0, 0.0])
    assert np.isclose(np.linalg.norm(far), 0.05)  # the speed cap
    batch = centroid_alignment_velocity(np.tile(pose, (2, 1)), [[-0.05, 0.0], [-0.05, 0.02]], goal)
    assert np.allclose(batch, [on_line, off])


def test_rotate_controller_speed_and_heading_tracking():
    v = rotate_push_velocity([0, 0, 0.0], 0.2, heading=math.pi / 2)
    assert np.allclose(v, [0.0, 0.1 * 0.2])
    assert np.isclose(np.linalg.norm(rotate_push_velocity([0, 0, 0.0], math.pi, 0.0)), 0.05)  # capped
    ctl = RotatePushController(math.pi, heading=0.0)
    ctl(np.array([0, 0, 0.0]), np.zeros(2), 0.0)
    v = ctl(np.array([0, 0, 0.1]), np.zeros(2), 0.1)  # the object turned 0.1 rad
    assert np.isclose(ctl.heading, 0.9 * 0.1)
    assert np.allclose(v / np.linalg.norm(v), [math.cos(0.09), math.sin(0.09)])


def test_push_stability_score_is_the_mean_distance_from_the_line():
    goal = [0.3, 0.0]
    assert push_stability_score([[0, 0], [0.1, 0], [0.2, 0]], goal) == 0.0
    assert np.isclose(push_stability_score([[0, 0], [0.1, 0.01], [0.2, -0.03]], goal), 0.02)


# --- the closed-loop PyBullet push -------------------------------------------------------------
@pytest.fixture(scope="module")
def box_world():
    with PushWorld(load_object("box_uniform")) as w:
        yield w


def test_push_controlled_records_paths_under_closed_loop_velocity_control(box_world):
    w = box_world
    assert isinstance(w, ControlledPushing)
    w.reset((0.0, 0.0, 0.0))
    seen = []

    def controller(pose, pusher, t):
        seen.append((pose.copy(), pusher.copy(), t))
        return CentroidAlignmentController([0.0, 0.3])(pose, pusher, t)

    r = w.push_controlled((0.0, -0.045), controller, 2.0, dt=0.05)
    assert isinstance(r, ControlledPushResult)
    assert r.object_path.shape == (41, 3) and r.pusher_path.shape == (41, 2) and r.commands.shape == (40, 2)
    assert np.allclose(np.diff(r.times), 0.05) and np.isclose(r.duration_s, 2.0)
    assert len(seen) == 40 and np.allclose(seen[5][0], r.object_path[5]) and np.allclose(seen[5][1], r.pusher_path[5])
    assert r.contact_steps > 0 and not (r.tipped or r.off_table)
    moved = r.object_path[-1, :2] - r.object_path[0, :2]
    assert 0.03 < moved[1] < 0.07 and abs(moved[0]) < 0.005  # 2 s at about 3 cm/s towards +y
    assert np.all(np.diff(r.pusher_path[:, 1]) > -1e-4)  # the pusher kept going forwards
    with pytest.raises(InvalidArgument):
        w.push_controlled(r.pose_after[:2], controller, 1.0)  # inside the object
    with pytest.raises(InvalidArgument):
        w.push_controlled((0.0, -0.045), lambda *a: np.array([5.0, 0.0]), 1.0)  # 5 m/s: a unit mistake
    with pytest.raises(InvalidArgument):
        w.push_controlled((0.0, -0.045), controller, -1.0)


def test_trials_score_a_stable_and_an_unstable_contact(box_world):
    spec = load_object("box_uniform")
    w = box_world
    centre_push = straight_trial(w, spec, 0.15625, (0.0, 0.0, 0.4))  # middle of the long side
    corner_push = straight_trial(w, spec, 0.02, (0.0, 0.0, 0.4))  # next to a corner
    assert centre_push.ok and corner_push.ok
    assert centre_push.score < corner_push.score
    assert centre_push.object_path.shape[1] == 3 and len(centre_push.object_path) == 151  # 5 s at 30 Hz
    rot = rotate_trial(w, spec, 0.02, (0.0, 0.0, 0.4))
    assert rot.ok and rot.score > 0.2 and np.isclose(rot.score + rot.heading_error, math.pi, atol=1e-6)


# --- learner -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained():
    """A small model from real trials: 12 contacts per object and controller on two shapes."""
    data = {"straight": ([], []), "rotate": ([], [])}
    for name in ("box_uniform", "hexagon"):
        spec = load_object(name)
        rng = np.random.default_rng(7)
        with PushWorld(spec) as w:
            for s, yaw in zip(rng.random(12), rng.uniform(-3, 3, 12)):
                for kind, trial in (("straight", straight_trial), ("rotate", rotate_trial)):
                    res = trial(w, spec, float(s), (0.0, 0.0, float(yaw)))
                    data[kind][0].append(shape_features(spec, [s])[0])
                    data[kind][1].append(res.score)
    return HermansModel.fit(straight=(np.array(data["straight"][0]), np.array(data["straight"][1])),
                            rotate=(np.array(data["rotate"][0]), np.array(data["rotate"][1])))


def test_numpy_prediction_matches_sklearn_and_the_file_round_trips(tmp_path, trained):
    from sklearn.svm import SVR

    reg = trained.straight
    svr = SVR(kernel="precomputed", C=STRAIGHT.C, epsilon=STRAIGHT.epsilon).fit(
        STRAIGHT.kernel(reg.features, reg.features), reg.targets)
    z = shape_features(load_object("triangle"), np.linspace(0, 1, 20, endpoint=False))
    assert np.allclose(reg.predict(z), svr.predict(STRAIGHT.kernel(z, reg.features)), atol=1e-9)
    path = trained.save(tmp_path / "h.safetensors", extra_meta={"note": "test"})
    back = HermansModel.load(path)
    assert np.allclose(back.predict_straight(z), trained.predict_straight(z))
    assert np.allclose(back.predict_rotate(z), trained.predict_rotate(z))
    assert back.meta["note"] == "test" and isinstance(back.straight, ScoreRegressor)
    with pytest.raises(ModelError, match="not a Hermans model"):
        HermansModel.load(default_models_dir() / "box_uniform.safetensors")  # a forward model
    (tmp_path / "cut.safetensors").write_bytes(path.read_bytes()[:200])
    with pytest.raises(ModelError):
        HermansModel.load(tmp_path / "cut.safetensors")
    with pytest.raises(ModelError, match="does not exist"):
        HermansModel.load(tmp_path / "missing.safetensors")
    assert np.allclose(log_score([0.0, 0.01], "straight"), [math.log(1e-4), math.log(0.01)])


# --- policy and contact prior -------------------------------------------------------------------
def _run(spec, task, start, goal, model, tol=(0.05, math.radians(10))):
    with PushWorld(spec) as w:
        w.reset(start)
        policy = HermansPolicy(spec, task, model=model, position_tolerance=tol[0])
        goal = np.asarray(goal, float)

        def success(p):
            near = math.hypot(p[0] - goal[0], p[1] - goal[1]) <= tol[0]
            turned = abs(float(se2.angle_difference(p[2], goal[2]))) <= tol[1]
            return {"reposition": near, "reorient": turned, "both": near and turned}[task]

        return run_policy(policy, w.observe, w.execute, goal, success, 25, 0)


def test_policy_moves_the_object_to_a_goal_in_pybullet(trained):
    spec = load_object("box_uniform")
    rec = _run(spec, "reposition", (0.0, 0.0, 0.5), (0.2, 0.1, 0.5), trained)
    assert rec.policy == "hermans"
    assert rec.success, rec.final_pose
    start_gap = math.hypot(0.2, 0.1)
    assert math.hypot(rec.final_pose[0] - 0.2, rec.final_pose[1] - 0.1) < start_gap / 3
    rec = _run(spec, "reorient", (0.0, 0.0, 0.0), (0.0, 0.0, 1.5), trained)
    assert rec.success and rec.num_pushes <= 15


def test_policy_refuses_bad_arguments(trained):
    with pytest.raises(InvalidArgument):
        HermansPolicy("box_uniform", "fly", model=trained)
    with pytest.raises(InvalidArgument):
        HermansPolicy("box_uniform", "both", model=trained, step_min=0.05, step_max=0.01)
    with pytest.raises(InvalidArgument):
        HermansPolicy("box_uniform", model=HermansModel(trained.straight, None))  # needs both regressors


def test_contact_weights_favour_predicted_stable_contacts(trained):
    spec = load_object("box_uniform")
    s = np.linspace(0, 1, 64, endpoint=False)
    p = contact_weights(spec, s, model=trained)
    assert p.shape == (64,) and np.all(p > 0) and np.isclose(p.sum(), 1.0)
    pred = trained.predict_straight(shape_features(spec, s))
    assert p[np.argmin(pred)] > p[np.argmax(pred)]
    prior = StabilityPrior(spec, trained)
    a, b = prior.sample(np.random.default_rng(3), 500), prior.sample(np.random.default_rng(3), 500)
    assert np.array_equal(a, b) and np.all((a >= 0) & (a < 1))
    assert np.isclose(np.mean(prior.density), 1.0)
    with pytest.raises(InvalidArgument):
        contact_weights(spec, [], model=trained)
    from pokeplan.hermans import search_prior
    from pokeplan.search import ContactPrior

    sp = search_prior(spec, trained, cells=64)
    assert isinstance(sp, ContactPrior) and sp.name == "hermans"
    assert np.allclose(sp.weights, prior_weights := StabilityPrior(spec, trained, grid=64).cell_p)
    assert np.argmax(prior_weights) == np.argmin(trained.predict_straight(shape_features(spec, (np.arange(64) + 0.5) / 64)))


@pytest.mark.skipif(not (default_models_dir() / "hermans.safetensors").is_file(), reason="no shipped Hermans model")
def test_the_shipped_model_loads_by_default():
    policy = HermansPolicy(load_object("triangle"), "both")
    assert policy.model.straight is not None and policy.model.rotate is not None
    assert policy.model.meta.get("objects")


def test_spec_is_required_to_be_an_object():
    with pytest.raises(InvalidArgumentType):
        HermansPolicy(3.0)


def test_policy_runs_on_a_world_that_is_not_pybullet(trained):
    from kinematic_world import KinematicWorld

    spec = load_object("hexagon")
    w = KinematicWorld(spec)
    w.reset((0.0, 0.0, 0.3))
    goal = np.array([-0.15, 0.1, 0.3])
    assert not isinstance(w, ControlledPushing)  # the policy needs only observe and execute
    rec = run_policy(HermansPolicy(spec, "reposition", model=trained), w.observe, w.execute, goal,
                     lambda p: math.hypot(p[0] - goal[0], p[1] - goal[1]) <= 0.02, 25, 0)
    assert rec.success and all(0.01 - 1e-9 <= s.push.distance <= 0.03 + 1e-9 for s in rec.steps)


def test_cli_runs_the_hermans_policy_and_prior():
    import json

    from click.testing import CliRunner

    from pokeplan.cli import main

    res = CliRunner().invoke(main, ["run", "--goal", "0.2,0.1,0.5", "--policy", "hermans", "--no-adapt", "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output)
    assert rec["success"] and rec["policy"] == "hermans"
    res = CliRunner().invoke(main, ["plan", "--goal", "0.2,0.1,0.5", "--contact-prior", "hermans"])
    assert res.exit_code == 0 and res.output.startswith("exact:")
    res = CliRunner().invoke(main, ["plan", "--goal", "0.2,0.1,0.5", "--model", "hermans"])
    assert res.exit_code == 2 and "not a forward model" in res.output
