"""Model kinds beyond one network: ensembles, physics and residual files, and online adaptation."""

import json
import math

import numpy as np
import pytest

from pokeplan.adapt import AdaptOptions, OnlineAdapter
from pokeplan.composite import CompositeModel, fit_model
from pokeplan.dataset import Dataset
from pokeplan.errors import InvalidArgument
from pokeplan.explore import explore
from pokeplan.model import ForwardModel, ModelConfig, ModelError, load_model
from pokeplan.objects import load_object

FAST = ModelConfig(max_epochs=120, patience=25)


@pytest.fixture(scope="module")
def explored(tmp_path_factory):
    """400 real PyBullet samples of the uniform box."""
    path = tmp_path_factory.mktemp("data") / "box.sqlite"
    explore(load_object("box_uniform"), 400, path, seed=3, workers=1)
    with Dataset.open(path) as ds:
        return path, ds.spec, ds.arrays()


@pytest.fixture(scope="module")
def ensemble(explored):
    _, spec, a = explored
    return fit_model(a["features"], a["displacement"], "ensemble", spec, FAST, seed=0, members=4)


def _pushes(spec, rng, n, s_range=(0.0, 1.0)):
    """Features (n, 5) of random pushes with the contact parameter s in ``s_range``."""
    s = rng.uniform(*s_range, n)
    controls = np.column_stack([s, rng.uniform(-0.45, 0.45, n), rng.uniform(0.01, 0.08, n)])
    return spec.features(controls)


def test_ensemble_predicts_the_members_mean_and_their_spread(ensemble, explored, rng):
    _, spec, a = explored
    m = ensemble.model
    assert m.kind == "ensemble" and len(m.members) == 4
    f = _pushes(spec, rng, 50)
    preds = np.stack([net.predict(f) for net in m.members])
    mean, spread = m.predict_with_uncertainty(f)
    assert np.allclose(m.predict(f), preds.mean(axis=0))
    assert np.allclose(mean, preds.mean(axis=0)) and np.allclose(spread, preds.std(axis=0, ddof=1))
    assert np.all(spread > 0)  # bootstrap resamples and seeds make members differ
    # the members trained on different resamples: their weights differ
    assert not np.allclose(m.members[0].weights[0][0], m.members[1].weights[0][0])
    assert ensemble.test.translation_error_m < 0.01


def test_ensemble_spread_is_larger_away_from_the_data(explored):
    """Members trained on pushes at one half of the perimeter disagree more on the other half."""
    _, spec, a = explored
    s = spec.contour.project(a["features"][:, :2])
    near = (s > 0.02) & (s < 0.48)
    res = fit_model(a["features"][near], a["displacement"][near], "ensemble", spec, FAST, seed=1, members=4)
    rng = np.random.default_rng(7)
    _, on = res.model.predict_with_uncertainty(_pushes(spec, rng, 400, (0.05, 0.45)))
    _, off = res.model.predict_with_uncertainty(_pushes(spec, rng, 400, (0.55, 0.95)))
    assert off[:, :2].mean() > 1.5 * on[:, :2].mean()
    assert off[:, 2].mean() > 1.5 * on[:, 2].mean()


def test_ensemble_file_round_trip_and_load_by_name(ensemble, tmp_path, monkeypatch, rng, explored):
    _, spec, _ = explored
    path = ensemble.model.save(tmp_path / "box_ens.safetensors")
    back = load_model(path)
    assert isinstance(back, CompositeModel) and back.kind == "ensemble" and len(back.members) == 4
    f = _pushes(spec, rng, 20)
    assert np.allclose(back.predict(f), ensemble.model.predict(f), atol=1e-6)
    assert np.allclose(back.predict_with_uncertainty(f)[1], ensemble.model.predict_with_uncertainty(f)[1], atol=1e-6)
    assert back.object_name == "box_uniform" and back.meta["ensemble"]["members"] == 4
    monkeypatch.setenv("POKEPLAN_MODELS", str(tmp_path))
    assert load_model("box_ens").kind == "ensemble"
    with pytest.raises(ModelError, match="not one network"):
        ForwardModel.load(path)


def test_a_file_of_unknown_kind_is_a_clear_error(ensemble, tmp_path):
    from pokeplan.model import write_model_file

    net = ensemble.model.members[0]
    meta = {"format_version": 2, "kind": "gaussian_process", "config": net.config.to_dict(), "layers": 2}
    path = write_model_file(tmp_path / "gp.safetensors", net.tensors(), meta)
    with pytest.raises(ModelError, match="unknown kind 'gaussian_process'"):
        load_model(path)
    meta = {"format_version": 2, "kind": "ensemble", "members": []}
    path = write_model_file(tmp_path / "empty.safetensors", {}, meta)
    with pytest.raises(ModelError, match="malformed"):
        load_model(path)


def test_one_network_files_still_load_as_networks(tmp_path, explored):
    m = load_model("box_uniform")  # a format 1 file: no kind
    assert isinstance(m, ForwardModel) and m.kind == "mlp"
    path = m.save(tmp_path / "again.safetensors")
    meta = json.loads(path.read_bytes()[8:8 + int.from_bytes(path.read_bytes()[:8], "little")])["__metadata__"]
    doc = json.loads(meta["pokeplan_model"])
    assert doc["format_version"] == 1 and "kind" not in doc  # what an older pokeplan reads
    assert isinstance(load_model(path), ForwardModel)


@pytest.mark.parametrize("kind", ["physics", "residual"])
def test_physics_and_residual_models_fit_round_trip_and_load_by_name(kind, explored, tmp_path, monkeypatch, rng):
    _, spec, a = explored
    res = fit_model(a["features"], a["displacement"], kind, spec, FAST, seed=0, members=2 if kind == "residual" else 1)
    m = res.model
    assert m.kind == kind and m.prior is not None and len(m.members) == (2 if kind == "residual" else 0)
    # fitted on real pushes of a uniform box: the centre of mass stays near the centre
    assert np.hypot(*m.prior.com) < 0.005
    assert res.test.translation_error_m < 0.008 and res.test.angle_error_rad < 0.09
    m.save(tmp_path / f"box_{kind}.safetensors")
    monkeypatch.setenv("POKEPLAN_MODELS", str(tmp_path))
    back = load_model(f"box_{kind}")
    f = _pushes(spec, rng, 20)
    assert back.kind == kind and np.allclose(back.predict(f), m.predict(f), atol=1e-6)
    assert back.meta["physics_fit"]["params"] == m.meta["physics_fit"]["params"]


def test_a_residual_model_predicts_physics_plus_networks(explored, rng):
    _, spec, a = explored
    m = fit_model(a["features"], a["displacement"], "residual", spec, FAST, seed=0).model
    f = _pushes(spec, rng, 30)
    assert np.allclose(m.predict(f), m.prior.predict(f) + m.members[0].predict(f))


def test_the_planner_plans_with_an_ensemble(ensemble):
    from pokeplan.planner import Planner

    plan = Planner(ensemble.model).plan((0.0, 0.0, 0.0), (0.12, 0.05, 0.5), time_limit=5.0, seed=0)
    assert plan.status == "exact" and plan.num_pushes >= 1


# --- online adaptation ---------------------------------------------------------------------------
def _executed_pushes(object_name: str, n: int, seed: int):
    """(features (n, 5), observed displacements (n, 3)) of random pushes in real PyBullet, the
    object put back at the origin before each push."""
    from pokeplan.worlds import make_world

    spec = load_object(object_name)
    rng = np.random.default_rng(seed)
    world = make_world(spec, None, seed, False)
    feats, disps = [], []
    try:
        for _ in range(n):
            world.reset((0.0, 0.0, 0.0))
            control = np.array([rng.uniform(0, 1), rng.uniform(-0.4, 0.4), rng.uniform(0.02, 0.06)])
            before = world.observe()
            world.execute(spec.push_at(before, control, 0.01, 0.005))
            from pokeplan import se2

            feats.append(spec.features(control[None])[0])
            disps.append(se2.relative(before, world.observe()))
    finally:
        world.close()
    return np.array(feats), np.array(disps)


def _mean_error(model, f, y):
    p = model.predict(f)
    return float(np.mean(np.hypot(*(p[:, :2] - y[:, :2]).T))), float(np.mean(np.abs(p[:, 2] - y[:, 2])))


def test_last_layer_adaptation_lowers_the_error_on_an_off_centre_object():
    """box_corner (centre of mass 2.8 cm off) with the uniform box's network: after 12 executed
    pushes the adapted model predicts 12 fresh pushes better than the model it started from."""
    base = load_model("box_uniform")
    f, y = _executed_pushes("box_corner", 24, seed=0)
    adapter = OnlineAdapter(base, AdaptOptions(method="last_layer"))
    for i in range(12):
        adapted = adapter.update(f[i], y[i])
    t0, a0 = _mean_error(base, f[12:], y[12:])
    t1, a1 = _mean_error(adapted, f[12:], y[12:])
    assert a1 < 0.8 * a0 and t1 < t0
    assert adapter.summary()["updates"] == 12 and adapter.initial is base
    assert _mean_error(load_model("box_uniform"), f[12:], y[12:]) == (t0, a0)  # the start model is unchanged


def test_physics_adaptation_finds_the_centre_of_mass_and_lowers_the_error():
    """box_corner (centre of mass at (-2.5, -1.2) cm) with the uniform box's network: after 12
    executed pushes the re-fitted centre of mass has moved most of the way there, and 12 fresh
    pushes are predicted better, in angle by a third at least."""
    base = load_model("box_uniform")
    f, y = _executed_pushes("box_corner", 24, seed=0)
    adapter = OnlineAdapter(base, AdaptOptions(method="physics"))
    for i in range(12):
        adapted = adapter.update(f[i], y[i])
    p = adapter.summary()["parameters"]
    start = adapter.summary()["start_parameters"]
    assert abs(start["com_x"]) < 0.003 and abs(start["com_y"]) < 0.003  # the network's proxy: a centred box
    assert p["com_x"] < -0.015 and p["com_y"] < -0.006
    t0, a0 = _mean_error(base, f[12:], y[12:])
    t1, a1 = _mean_error(adapted, f[12:], y[12:])
    assert a1 < 0.67 * a0 and t1 < t0


def test_with_centre_of_mass_corrects_the_model_for_a_known_off_centre_object():
    """The uniform box's network corrected to box_corner's true centre of mass predicts box_corner's
    pushes (real PyBullet) better than the network itself, in angle by a third at least; the
    network is unchanged."""
    from pokeplan.adapt import with_centre_of_mass

    f, y = _executed_pushes("box_corner", 12, seed=1)
    t0, a0 = _mean_error(load_model("box_uniform"), f, y)
    base = load_model("box_uniform")
    corrected = with_centre_of_mass(base, load_object("box_corner").com_offset)
    t1, a1 = _mean_error(corrected, f, y)
    assert a1 < 0.67 * a0 and t1 < t0
    assert _mean_error(base, f, y) == (t0, a0)  # the model it was given is unchanged


def test_with_centre_of_mass_moves_a_physics_model_and_checks_its_input():
    """A physics-only model gets its prior's centre of mass moved by the difference to its own
    object's; its own centre changes nothing; bad centres and non-models are one-line errors."""
    from pokeplan.adapt import with_centre_of_mass
    from pokeplan.errors import InvalidArgumentType
    from pokeplan.physics import QuasiStaticModel

    spec = load_object("box_uniform")
    phys = CompositeModel(QuasiStaticModel(spec.contour, ls_scale=1.2, pusher_friction=0.2, com=(0.001, 0.0)), [],
                          {"object": spec.to_dict()})
    moved = with_centre_of_mass(phys, (0.01, -0.005))
    assert np.allclose(moved.prior.params[2:], (0.011, -0.005)) and np.allclose(phys.prior.params[2:], (0.001, 0.0))
    assert np.allclose(moved.prior.params[:2], (1.2, 0.2))
    f = spec.features(np.array([[0.2, 0.1, 0.05], [0.6, -0.3, 0.04]]))
    assert np.allclose(with_centre_of_mass(phys, spec.com_offset).predict(f), phys.predict(f))
    with pytest.raises(InvalidArgument, match="inside the footprint"):
        with_centre_of_mass(phys, (0.2, 0.0))
    with pytest.raises(InvalidArgument, match="two finite numbers"):
        with_centre_of_mass(phys, (0.01, float("nan")))
    with pytest.raises(InvalidArgumentType, match="two numbers"):
        with_centre_of_mass(phys, ("a", "b"))
    with pytest.raises(InvalidArgumentType, match="forward model"):
        with_centre_of_mass("box_uniform", (0.0, 0.0))


def test_adaptation_options_are_checked():
    with pytest.raises(InvalidArgument, match="adapt method"):
        AdaptOptions(method="magic")
    with pytest.raises(InvalidArgument, match="window"):
        AdaptOptions(window=0)


def test_auto_weighs_the_correction_by_how_well_it_predicts_the_pushes():
    """auto compares the start model and the physics correction by the likelihood of the run's pushes,
    each predicted before it is learned from, and plans with the start model plus the correction's
    posterior probability times its change: a push the start model predicted well speaks for it (the
    correction, unsure of its parameters, predicts a wider distribution); a push turned far more than
    it said speaks for the correction; later pushes that land where the start model says bring the
    weight down push by push, and the model back towards the start model."""
    model = load_model("box_uniform")
    spec = load_object("box_uniform")
    f = spec.features(np.array([[0.3, 0.2, 0.05], [0.5, -0.2, 0.04], [0.1, 0.1, 0.06], [0.7, 0.0, 0.05],
                                [0.9, 0.3, 0.03], [0.2, -0.1, 0.05]]))
    as_predicted = OnlineAdapter(model)
    as_predicted.update(f[0], model.predict(f[:1])[0])
    assert as_predicted.chosen == "none" and as_predicted.weight < 0.5
    np.testing.assert_allclose(as_predicted.model.predict(f), model.predict(f), atol=1e-4)
    adapter = OnlineAdapter(model)
    y0 = model.predict(f[:1])[0] + (0.0, 0.0, 0.3)  # turned far more than the model says
    adapted = adapter.update(f[0], y0)
    scores = adapter.last_info["log_scores"]
    assert adapter.chosen == "physics" and adapter.weight > 0.5 and scores["physics"] < scores["none"]
    assert adapter.last_info["one_step_errors"]["none"] == adapter.last_info["one_step_errors"]["physics"]
    full = adapter._candidates["physics"].model  # the whole correction
    change = np.abs(full.predict(f[1:]) - model.predict(f[1:]))
    assert change.max() > 0.01  # it turns these pushes by more than 0.01 rad
    np.testing.assert_allclose(adapted.predict(f[1:]) - model.predict(f[1:]),
                               adapter.weight * (full.predict(f[1:]) - model.predict(f[1:])), atol=2e-3)
    weights = [adapter.weight]
    for k in range(1, len(f)):  # pushes as the start model predicts them: it was right after all
        adapter.update(f[k], model.predict(f[k:k + 1])[0])
        weights.append(adapter.weight)
    assert all(b < a for a, b in zip(weights, weights[1:])) and weights[2] < 0.5 and adapter.chosen == "none"


def test_a_run_with_adaptation_gives_the_planner_its_model_back():
    from pokeplan.bench import simulate_run
    from pokeplan.execute import ExecutionOptions

    model = load_model("box_uniform")
    rec = simulate_run((0.15, 0.05, 0.6), (0, 0, 0), "box_corner", model, None, "kayser", "both", seed=0,
                       options=ExecutionOptions(adapt=True), success_tolerance=(0.05, math.radians(10)))
    assert rec.success and rec.adaptation["method"] == "auto" and 0.0 <= rec.adaptation["weight"] <= 1.0
    assert set(rec.adaptation["log_scores"]) == {"none", "physics"}  # last_layer is no candidate of auto
    assert rec.adaptation["updates"] == rec.num_pushes
    assert rec.to_dict()["adaptation"]["updates"] == rec.num_pushes


# --- the command line ------------------------------------------------------------------------------
def _cli(*args):
    from click.testing import CliRunner

    from pokeplan.cli import main

    res = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in res.output
    return res


def test_cli_fits_each_kind_and_evaluates_it(explored, tmp_path):
    path, _, _ = explored
    for kind, extra in (("physics", []), ("residual", ["--ensemble", 2]), ("ensemble", ["--ensemble", 3])):
        out = tmp_path / f"{kind}.safetensors"
        res = _cli("fit", path, "--out", out, "--kind", kind, "--epochs", 40, "--json", *extra)
        assert res.exit_code == 0, res.output
        info = json.loads(res.output.splitlines()[-1])
        assert info["kind"] == kind and info["translation_error_m"] < 0.012
        assert (info["physics"] is None) == (kind == "ensemble")
        res = _cli("evaluate", out, path, "--json")
        assert res.exit_code == 0 and json.loads(res.output)["n"] == 400
    res = _cli("plan", "--goal", "0.1,0.05,0.4", "--model", tmp_path / "ensemble.safetensors", "--risk", 0.5,
               "--max-iterations", 3000, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["status"] == "exact"


def test_cli_refuses_search_for_other_kinds(explored, tmp_path):
    path, _, _ = explored
    res = _cli("fit", path, "--out", tmp_path / "m.safetensors", "--kind", "physics", "--search", 3)
    assert res.exit_code == 2 and "--search tunes one network" in res.output
    assert not (tmp_path / "m.safetensors").exists()


def test_cli_run_reports_adaptation_and_no_adapt_turns_it_off():
    res = _cli("run", "--goal", "0.12,0.04,0.5", "--object", "box_corner", "--json")
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output)
    assert rec["adaptation"]["method"] == "auto" and rec["adaptation"]["updates"] == rec["num_pushes"]
    res = _cli("run", "--goal", "0.12,0.04,0.5", "--object", "box_corner", "--json", "--no-adapt")
    assert res.exit_code == 0 and json.loads(res.output)["adaptation"] is None


def test_the_executor_gives_the_planner_its_model_back_and_never_writes_it(tmp_path):
    """After a run with adaptation, and after one whose world raises, the planner holds the very
    model it started with, and the model file is byte for byte unchanged."""
    import hashlib

    from pokeplan.execute import ExecutionOptions, Executor, SimulatedWorld
    from pokeplan.planner import Planner
    from pokeplan.worlds import make_world

    path = load_model("box_uniform").save(tmp_path / "box.safetensors")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    planner = Planner(str(path))
    start_model = planner.model
    world = make_world(load_object("box_corner"), None, 0, False)
    try:
        sim = SimulatedWorld(world)
        rec = Executor(planner, sim.observe, sim.execute, ExecutionOptions(adapt=True)).run((0.12, 0.04, 0.4))
        assert rec.adaptation["updates"] >= 1 and planner.model is start_model

        calls = []

        def broken(push):
            sim.execute(push)
            calls.append(push)
            if len(calls) == 2:
                raise RuntimeError("the arm stopped")

        with pytest.raises(RuntimeError, match="the arm stopped"):
            Executor(planner, sim.observe, broken, ExecutionOptions(adapt=True)).run((-0.1, 0.1, 1.0))
        assert planner.model is start_model
    finally:
        world.close()
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest


def test_risk_needs_the_kayser_planner():
    from pokeplan.planner import Planner

    with pytest.raises(InvalidArgument, match="risk needs the Kayser planner; OMPL's EST scores no candidates"):
        Planner("box_uniform", planner="est", risk=1.0)
    Planner("box_uniform", planner="est", risk=0.0)  # no risk: every planner
