"""Models conditioned on the centre of mass: the network, its file, the posterior and online adaptation."""

import numpy as np
import pytest

from pokeplan.adapt import AdaptOptions, OnlineAdapter, with_centre_of_mass
from pokeplan.composite import fit_model
from pokeplan.conditioned import ConditionedModel, com_posterior, fit_conditioned, fit_noise_model
from pokeplan.errors import InvalidArgument
from pokeplan.model import ForwardModel, ModelConfig, load_model
from pokeplan.objects import load_object
from pokeplan.physics import QuasiStaticModel

CENTRES = [(-0.02, -0.01), (-0.02, 0.01), (0.0, 0.0), (0.02, -0.01), (0.02, 0.01), (0.0, 0.012), (0.01, -0.012)]


@pytest.fixture(scope="module")
def small():
    """A small conditioned model trained on the quasi-static model's pushes of the box at seven centres."""
    spec = load_object("box_uniform")
    rng = np.random.default_rng(0)
    f, c, y = [], [], []
    for com in CENTRES:
        controls = np.column_stack([rng.uniform(0, 1, 300), rng.uniform(-0.45, 0.45, 300), rng.uniform(0.01, 0.08, 300)])
        feats = spec.features(controls)
        f.append(feats)
        y.append(QuasiStaticModel(spec.contour, com=com).predict(feats))
        c.append(np.tile(com, (300, 1)))
    config = ModelConfig(hidden=(48,), max_epochs=150, patience=30)
    fit = fit_conditioned(np.concatenate(f), np.concatenate(c), np.concatenate(y), config, seed=0,
                          object_spec=spec.to_dict())
    return spec, fit


def _controls(rng, n):
    return np.column_stack([rng.uniform(0, 1, n), rng.uniform(-0.4, 0.4, n), rng.uniform(0.02, 0.06, n)])


def test_a_conditioned_model_is_a_network_at_its_centre(small, tmp_path):
    """At a fixed centre the model predicts what the whole network predicts with that centre as
    input; ``at`` moves it without changing the original; the file round-trips with its centre."""
    spec, fit = small
    model = fit.model
    assert isinstance(model, ForwardModel) and model.kind == "conditioned"
    assert np.allclose(model.com, spec.com_offset) and np.allclose(model.com_range, [[-0.02, 0.02], [-0.012, 0.012]])
    f = spec.features(_controls(np.random.default_rng(1), 20))
    moved = model.at((0.015, -0.008))
    assert np.allclose(moved.predict(f), model.predict_at(f, np.tile((0.015, -0.008), (20, 1))), atol=1e-5)
    assert np.allclose(model.predict(f), model.predict_at(f, np.zeros((20, 2))), atol=1e-5)
    assert not np.allclose(moved.predict(f), model.predict(f), atol=1e-4)  # the centre matters
    grid = model.predict_grid(f, [(0.0, 0.0), (0.015, -0.008)])
    assert grid.shape == (2, 20, 3) and np.allclose(grid[1], moved.predict(f), atol=1e-5)
    path = moved.save(tmp_path / "com.safetensors")
    back = load_model(path)
    assert isinstance(back, ConditionedModel) and np.allclose(back.com, (0.015, -0.008))
    assert np.array_equal(back.predict(f), moved.predict(f)) and back.describe().startswith("conditioned")


def test_the_network_learned_what_the_centre_changes(small):
    """Pushes of the quasi-static box with its centre at (0.02, 0.01): the model told that centre
    predicts them better, in angle by half, than told the mirrored centre (-0.02, -0.01)."""
    spec, fit = small
    f = spec.features(_controls(np.random.default_rng(4), 200))
    y = QuasiStaticModel(spec.contour, com=(0.02, 0.01)).predict(f)
    right = np.mean(np.abs(fit.model.at((0.02, 0.01)).predict(f) - y)[:, 2])
    wrong = np.mean(np.abs(fit.model.at((-0.02, -0.01)).predict(f) - y)[:, 2])
    assert right < 0.5 * wrong


def test_the_planner_plans_with_a_conditioned_model(small):
    from pokeplan.planner import Planner

    spec, fit = small
    plan = Planner(fit.model.at((0.01, 0.005))).plan((0.0, 0.0, 0.0), (0.12, 0.05, 0.5), time_limit=5.0, seed=0)
    assert plan.status == "exact" and plan.num_pushes >= 1


def test_bad_centres_and_kinds_are_clear_errors(small):
    spec, fit = small
    with pytest.raises(InvalidArgument, match="outside the range"):
        fit.model.at((0.05, 0.0))
    with pytest.raises(InvalidArgument, match="two finite numbers"):
        fit.model.at((0.0, float("nan")))
    with pytest.raises(InvalidArgument, match="centres of mass"):
        fit_conditioned(np.zeros((60, 5)) + 0.01, np.zeros((60, 2)), np.zeros((60, 3)))
    with pytest.raises(InvalidArgument, match="fit_conditioned"):
        fit_model(np.zeros((60, 5)), np.zeros((60, 3)), "conditioned", spec)
    with pytest.raises(InvalidArgument, match="conditioned on the centre of mass"):
        OnlineAdapter(load_model("box_uniform"), AdaptOptions(method="latent"))
    with pytest.raises(InvalidArgument, match="latent"):
        OnlineAdapter(fit.model, AdaptOptions(method="physics"))


def test_the_posterior_finds_a_centre_from_the_models_own_pushes(small):
    """Pushes predicted by the model at a known centre, with noise of its own size: the posterior
    mean lies near that centre and its spread shrinks with more pushes; without pushes it is the
    middle of the range."""
    spec, fit = small
    model = fit.model
    rng = np.random.default_rng(2)
    true = np.array([-0.013, 0.007])
    f = spec.features(_controls(rng, 30))
    y = model.predict_at(f, np.tile(true, (30, 1))) + rng.normal(0, 1, (30, 3)) * model.noise()
    mean3, cov3 = com_posterior(model, f[:3], y[:3])
    mean30, cov30 = com_posterior(model, f, y)
    assert np.linalg.norm(mean30 - true) < 0.004
    assert np.trace(cov30) < np.trace(cov3)
    mean0, cov0 = com_posterior(model, f[:0], y[:0])  # no pushes: the uniform prior's mean and covariance
    width = model.com_range[:, 1] - model.com_range[:, 0]
    assert np.allclose(mean0, model.com_range.mean(axis=1)) and np.allclose(np.diag(cov0), width ** 2 / 12, rtol=0.1)


def test_with_centre_of_mass_of_a_conditioned_model_is_the_network_at_that_centre(small):
    spec, fit = small
    f = spec.features(_controls(np.random.default_rng(3), 5))
    assert np.array_equal(with_centre_of_mass(fit.model, (0.01, 0.0)).predict(f), fit.model.at((0.01, 0.0)).predict(f))


def test_latent_adaptation_finds_box_corners_centre_in_pybullet():
    """The shipped box_com model (trained with the box's centre of mass moved over a range, none of
    them box_corner's) adapting to 12 executed pushes of box_corner in real PyBullet: its centre
    moves to within 6 mm of box_corner's, and 12 fresh pushes are predicted better than by the model
    at its start centre and better than by the uniform box's own network, in angle by a third at least."""
    from test_learning import _executed_pushes, _mean_error

    model = load_model("box_com")
    f, y = _executed_pushes("box_corner", 24, seed=0)
    adapter = OnlineAdapter(model, AdaptOptions())  # auto: latent for a conditioned model
    for i in range(12):
        adapted = adapter.update(f[i], y[i])
    info = adapter.summary()
    assert info["method"] == "latent" and info["updates"] == 12
    assert np.linalg.norm(np.array(info["com"]) - load_object("box_corner").com_offset) < 0.006
    t0, a0 = _mean_error(model, f[12:], y[12:])
    t1, a1 = _mean_error(adapted, f[12:], y[12:])
    tu, au = _mean_error(load_model("box_uniform"), f[12:], y[12:])
    assert a1 < 0.67 * a0 and t1 < t0 and a1 < 0.67 * au and t1 < tu


def test_the_spread_comes_from_the_uncertain_centre(small, tmp_path):
    """The start model (the centre uniform over the range) has a spread; a known centre has none; a
    smaller covariance gives a smaller spread; the covariance round-trips through the file."""
    spec, fit = small
    f = spec.features(_controls(np.random.default_rng(5), 30))
    mean, spread = fit.model.predict_with_uncertainty(f)
    assert np.all(spread[:, 2] > 0)
    # about the std of the predictions over centres drawn from that covariance (first order)
    draws = np.random.default_rng(6).multivariate_normal(fit.model.com, fit.model.com_cov, 400)
    draws = np.clip(draws, fit.model.com_range[:, 0], fit.model.com_range[:, 1])
    mc = fit.model.predict_grid(f, draws).std(axis=0)
    assert 0.5 < np.median(spread[:, 2] / mc[:, 2]) < 2.0
    known = fit.model.at((0.01, 0.0))
    assert not np.any(known.predict_with_uncertainty(f)[1])
    narrow = fit.model.at((0.0, 0.0), fit.model.com_cov / 16)
    assert np.mean(narrow.predict_with_uncertainty(f)[1]) < 0.5 * np.mean(spread)
    back = load_model(narrow.save(tmp_path / "narrow.safetensors"))
    assert np.allclose(back.com_cov, narrow.com_cov)


def _parts(model, tmp_path):
    """The tensors and metadata of ``model``'s file."""
    import json

    from pokeplan.files import safetensors_parts

    tensors, metadata = safetensors_parts(model.save(tmp_path / "parts.safetensors").read_bytes())
    return dict(tensors), json.loads(metadata["pokeplan_model"])


@pytest.mark.parametrize("damage, message", [
    (lambda t, m: t.pop("com_range"), "malformed"),
    (lambda t, m: t.update({"layer0.weight": t["layer0.weight"][:, :7].copy()}), "8 inputs"),
    (lambda t, m: t.update({"layer0.bias": t["layer0.bias"][:1].copy()}), "bias"),
    (lambda t, m: m.update({"com": [0.2, 0.0]}), "outside the range"),
    (lambda t, m: m.update({"com_cov": [[1e-4, 0.0], [0.0, -1e-4]]}), "positive semi-definite"),
    (lambda t, m: t.update({"com_range": np.array([[-1.0, 1.0], [-0.01, 0.01]])}), "com_range"),
    (lambda t, m: m.update({"noise_model": {"intercept": [0.001, 0.001]}}), "noise_model"),
    (lambda t, m: m.update({"noise_model": [1, 2, 3]}), "noise_model"),
    (lambda t, m: m["noise_model"].update({"planned_scale": [1.0, -1.0, 1.0]}), "planned scales"),
])
def test_a_damaged_conditioned_file_is_a_one_line_error(small, tmp_path, damage, message):
    from pokeplan.model import ModelError, write_model_file

    tensors, meta = _parts(small[1].model, tmp_path)
    damage(tensors, meta)
    path = write_model_file(tmp_path / "damaged.safetensors", tensors, meta)
    with pytest.raises(ModelError, match=message) as err:
        load_model(path)
    assert "\n" not in str(err.value)


def test_risk_planning_uses_the_centres_spread_and_other_adaptations_are_refused(small):
    from pokeplan.composite import CompositeModel
    from pokeplan.errors import InvalidArgumentType
    from pokeplan.search.problem import GoalRegion, PlannerOptions, SearchProblem

    spec, fit = small
    problem = SearchProblem(fit.model, spec, None, (0.0, 0.0, 0.0), GoalRegion((0.1, 0.0, 0.0)), PlannerOptions(risk=1.0))
    controls = _controls(np.random.default_rng(7), 16)
    poses, penalty = problem.successors_with_risk(np.zeros(3), controls)
    assert problem.uses_risk and np.all(penalty > 0)
    assert not np.any(SearchProblem(fit.model.at((0.0, 0.0)), spec, None, (0.0, 0.0, 0.0), GoalRegion((0.1, 0.0, 0.0)),
                                    PlannerOptions(risk=1.0)).successors_with_risk(np.zeros(3), controls)[1])
    with pytest.raises(InvalidArgument, match="latent"):
        OnlineAdapter(fit.model, AdaptOptions(method="last_layer"))
    with pytest.raises(InvalidArgument, match="centre of mass"):
        fit.model.with_output_correction(np.zeros((48, 3)), np.zeros(3))
    with pytest.raises(InvalidArgumentType, match="networks of the push alone"):
        CompositeModel(None, [fit.model], {})


def test_the_noise_line_is_recovered_and_scales_each_pushs_noise(small, tmp_path):
    """fit_noise_model finds the standard deviation's line in the push distance from absolute errors;
    push_noise gives each push its own (times the planned scale), kept through the file; a file
    without a noise model gives every push the mean held-out noise."""
    rng = np.random.default_rng(3)
    d = rng.uniform(0.01, 0.08, 20000)
    a, b = np.array([0.0006, 0.0004, 0.006]), np.array([0.06, 0.075, 1.3])
    nm = fit_noise_model(rng.normal(size=(len(d), 3)) * (a + d[:, None] * b), d)
    assert np.allclose(nm["intercept"], a, rtol=0.15)
    assert np.allclose(nm["slope_per_m"], b, rtol=0.05)
    for errors, distances in ((np.zeros((5, 3)), np.ones(5)), (np.zeros((20, 3)), np.full(20, 0.03))):
        with pytest.raises(InvalidArgument, match="at least 10"):
            fit_noise_model(errors, distances)

    spec, fit = small
    model = fit.model
    assert model.meta["noise_model"]["pushes"] == fit.model.meta["split"]["validation"]  # fitted on validation
    f = spec.features(np.array([[0.3, 0.0, 0.02], [0.3, 0.0, 0.07]]))
    scaled = with_noise_model(model, {**nm, "planned_scale": [2.0, 2.0, 2.0]})
    short, long = scaled.push_noise(f)
    assert np.all(long > short) and np.allclose(short, 2.0 * (np.array(nm["intercept"]) + 0.02 * np.array(nm["slope_per_m"])))
    assert np.allclose(load_model(scaled.save(tmp_path / "n.safetensors")).push_noise(f), scaled.push_noise(f))
    # the posterior weighs each push by its own noise unless the caller gives one for all
    y = scaled.at((0.01, 0.0)).predict(f) + np.array([[0.002, -0.002, 0.03], [0.002, -0.002, 0.03]])
    per_push = com_posterior(scaled, f, y)
    assert not np.allclose(per_push[0], com_posterior(scaled, f, y, noise=scaled.noise())[0])
    explicit = np.array([0.004, 0.004, 0.05])
    assert np.allclose(com_posterior(scaled, f, y, noise=explicit)[0], com_posterior(with_noise_model(scaled, None), f, y,
                                                                                      noise=explicit)[0])
    old = with_noise_model(scaled, None)
    assert np.allclose(old.push_noise(f), np.tile(old.noise(), (2, 1)))


def with_noise_model(model, noise_model):
    """``model`` as a file with ``noise_model`` (None: none, an older file) would give it."""
    meta = {k: v for k, v in model.meta.items() if k != "noise_model"}
    if noise_model is not None:
        meta["noise_model"] = noise_model
    return ConditionedModel.from_parts(model.tensors(), {**meta, "config": model.config.to_dict(),
                                                         "layers": len(model.full_weights)})


def test_the_shipped_box_com_has_a_noise_model_fitted_on_planned_runs():
    model = load_model("box_com")
    nm = model.meta["noise_model"]
    assert len(nm["planned_scale"]) == 3 and nm["planned_pushes"] > 100 and "com_noise.py" in nm["made_by"]
    import json
    from pathlib import Path

    record = Path(__file__).resolve().parents[1] / "experiments" / "results" / "com_noise.json"
    assert json.loads(record.read_text())["results"]["noise_model"] == nm  # the committed run wrote this file
    f = load_object("box_uniform").features(np.array([[0.3, 0.0, 0.02], [0.3, 0.0, 0.07]]))
    short, long = model.push_noise(f)
    assert np.all(long > 2.0 * short)  # a 7 cm push errs more than twice as much as a 2 cm one
