"""The forward model: loss, normalisation, files, inference paths, fitting and search."""

import json
import math
import sqlite3

import numpy as np
import pytest

from pokeplan.dataset import Dataset
from pokeplan.errors import InvalidArgument
from pokeplan.explore import explore
from pokeplan.model import (ForwardModel, ModelConfig, ModelError, check_training_data, encode_features,
                            fit, load_model, search, se2_loss_torch)
from pokeplan.objects import PushBounds, load_object


@pytest.fixture(scope="module")
def explored(tmp_path_factory):
    """300 real PyBullet samples of the uniform box."""
    path = tmp_path_factory.mktemp("data") / "box.sqlite"
    explore(load_object("box_uniform"), 300, path, seed=0, workers=1)
    with Dataset.open(path) as ds:
        return path, ds.spec, ds.arrays()


@pytest.fixture(scope="module")
def small_fit(explored):
    _, spec, a = explored
    return fit(a["features"], a["displacement"], ModelConfig(max_epochs=150, patience=30), seed=0,
               object_spec=spec.to_dict())


def test_loss_hand_computed():
    import torch

    pred = torch.tensor([[0.03, 0.04, 0.1], [0.0, 0.0, 3.1]], dtype=torch.float64)
    true = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -3.1]], dtype=torch.float64)
    # sample 1: 0.05 m + 0.5 * 0.1 rad; sample 2: the angle error wraps to 2 pi - 6.2
    expected = ((0.05 + 0.5 * 0.1) + 0.5 * (2 * math.pi - 6.2)) / 2
    assert float(se2_loss_torch(pred, true, 0.5)) == pytest.approx(expected, abs=1e-8)
    assert float(se2_loss_torch(pred[:1], true[:1], 2.0)) == pytest.approx(0.05 + 0.2, abs=1e-9)


def test_encoding_handles_the_angle_wrap():
    f = np.array([[0.05, 0.0, math.pi, 0.1, 0.03], [0.05, 0.0, -math.pi, 0.1, 0.03]])
    e = encode_features(f)
    assert e.shape == (2, 6)
    assert np.allclose(e[0], e[1])  # alpha = pi and -pi are the same normal


def test_normalisation_is_folded_exactly(small_fit, rng):
    """NumPy predict with folded layers equals an explicit normalise -> network -> de-standardise."""
    m = small_fit.model
    f = np.column_stack([rng.uniform(-0.05, 0.05, (200, 2)), rng.uniform(-np.pi, np.pi, 200),
                         rng.uniform(-0.5, 0.5, 200), rng.uniform(0.01, 0.08, 200)])
    x = encode_features(f)
    xn = 2 * (x - m.in_low) / (m.in_high - m.in_low) - 1
    assert np.allclose((xn + 1) / 2 * (m.in_high - m.in_low) + m.in_low, x)  # round trip
    h = xn
    for w, b in m.weights[:-1]:
        h = np.maximum(h @ w.T.astype(float) + b, 0)
    w, b = m.weights[-1]
    manual = (h @ w.T.astype(float) + b) * m.out_scale + m.out_mean
    assert np.allclose(m.predict(f), manual, atol=1e-5)


def test_numpy_and_torch_paths_agree(small_fit, rng):
    m = small_fit.model
    spec = load_object("box_uniform")
    f = spec.features(PushBounds().sample(rng, 5000))
    assert np.max(np.abs(m.predict(f) - m.predict_torch(f))) < 1e-6
    assert m.predict(f[:1]).shape == (1, 3)


def test_save_load_round_trip(small_fit, tmp_path, rng):
    m = small_fit.model
    path = m.save(tmp_path / "m.safetensors")
    again = ForwardModel.load(path)
    f = load_object("box_uniform").features(PushBounds().sample(rng, 100))
    assert np.array_equal(m.predict(f), again.predict(f))
    assert again.config == m.config and again.object_name == "box_uniform"
    for key in ("data_hash", "test_metrics", "baselines", "pokeplan_version", "object"):
        assert key in again.meta
    assert load_model(str(path)).meta["data_hash"] == m.meta["data_hash"]


def test_short_fit_beats_the_mean_predictor(small_fit):
    r = small_fit
    assert r.test.translation_error_m < 0.5 * r.baselines["mean"].translation_error_m
    assert r.test.angle_error_rad < 0.5 * r.baselines["mean"].angle_error_rad
    assert r.test.se2_error < r.baselines["linear"].se2_error
    assert r.best_val_loss == pytest.approx(min(r.val_loss))


def test_fit_is_deterministic(explored):
    _, spec, a = explored
    cfg = ModelConfig(max_epochs=5)
    r1 = fit(a["features"], a["displacement"], cfg, seed=3)
    r2 = fit(a["features"], a["displacement"], cfg, seed=3)
    assert r1.val_loss == r2.val_loss
    assert np.array_equal(r1.model.predict(a["features"]), r2.model.predict(a["features"]))


def test_a_moving_average_of_the_weights_is_what_training_validates_and_keeps(explored, tmp_path):
    """With ``ema_decay`` the network validated each epoch, kept and returned is the weights'
    moving average: the returned model's loss on the validation split is the curve's best, the
    curve is not the trained weights' curve, and the setting travels in the file."""
    import torch

    from pokeplan.model import split_indices

    _, spec, a = explored
    f, y = a["features"], a["displacement"]
    plain = fit(f, y, ModelConfig(max_epochs=40, patience=40), seed=2)
    avg = fit(f, y, ModelConfig(max_epochs=40, patience=40, ema_decay=0.9), seed=2)
    assert avg.val_loss != plain.val_loss
    _, va, _ = split_indices(len(f), 2)
    for r in (plain, avg):
        kept = float(se2_loss_torch(torch.as_tensor(r.model.predict(f[va])), torch.as_tensor(y[va]), 0.5))
        assert kept == pytest.approx(r.best_val_loss, rel=1e-4)
    back = load_model(avg.model.save(tmp_path / "ema.safetensors"))
    assert back.config.ema_decay == 0.9 and back.config == avg.model.config
    assert "ema_decay" not in plain.model.config.to_dict()  # files without it read as before in older versions
    with pytest.raises(InvalidArgument, match="ema_decay"):
        ModelConfig(ema_decay=1.0)


def test_search_picks_the_best_trial_by_validation(explored):
    _, spec, a = explored
    base = ModelConfig(max_epochs=12, patience=5)
    result, trials = search(a["features"], a["displacement"], 3, seed=1, base=base)
    assert len(trials) == 3
    best = min(trials, key=lambda t: t.val_loss)
    assert result.model.config == best.config
    assert result.best_val_loss == pytest.approx(best.val_loss)
    assert result.model.meta["search"]["best_trial"] == best.number
    json.dumps(result.model.meta)  # plain JSON, no NumPy scalars
    again, trials2 = search(a["features"], a["displacement"], 3, seed=1, base=base)
    assert [t.config for t in trials2] == [t.config for t in trials]


def test_bad_training_data():
    f = np.zeros((40, 5))
    t = np.zeros((40, 3))
    with pytest.raises(ModelError, match="at least 50"):
        check_training_data(f, t)
    f = np.random.default_rng(0).normal(size=(60, 5))
    t = np.zeros((60, 3))
    t[7, 1] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        check_training_data(f, t)
    with pytest.raises(ModelError, match="mixes objects"):
        check_training_data(f, np.zeros((60, 3)), ["a"] * 30 + ["b"] * 30)
    with pytest.raises(InvalidArgument, match="hidden width must be at least 1"):
        ModelConfig(hidden=(0,))
    with pytest.raises(InvalidArgument, match="learning_rate"):
        ModelConfig(learning_rate=1e12).check_trainable()


def test_bad_model_files(small_fit, tmp_path):
    path = small_fit.model.save(tmp_path / "m.safetensors")
    data = path.read_bytes()
    (tmp_path / "trunc.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match="truncated"):
        ForwardModel.load(tmp_path / "trunc.safetensors")
    from safetensors.numpy import save_file

    save_file({"w": np.zeros(3, np.float32)}, str(tmp_path / "foreign.safetensors"))
    with pytest.raises(ModelError, match="not a pokeplan model"):
        ForwardModel.load(tmp_path / "foreign.safetensors")
    header_len = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + header_len])
    meta = json.loads(header["__metadata__"]["pokeplan_model"])
    meta["format_version"] = 99
    from safetensors.numpy import load as st_load, save as st_save

    newer = st_save(st_load(data), metadata={"pokeplan_model": json.dumps(meta)})
    (tmp_path / "newer.safetensors").write_bytes(newer)
    with pytest.raises(ModelError, match="format 99"):
        ForwardModel.load(tmp_path / "newer.safetensors")
    with pytest.raises(ModelError, match="directory"):
        ForwardModel.load(tmp_path)
    with pytest.raises(ModelError, match="directory"):
        small_fit.model.save(tmp_path)
    with pytest.raises(ModelError, match="cannot write"):
        small_fit.model.save("/proc/m.safetensors")
    with pytest.raises(ModelError, match="unknown model"):
        load_model("no_such_model")


def test_cli_fit_and_evaluate(explored, tmp_path):
    from click.testing import CliRunner

    from pokeplan.cli import main

    path, spec, a = explored
    run = CliRunner().invoke
    res = run(main, ["fit", str(path), "--out", str(tmp_path / "m.safetensors"), "--epochs", "20", "--json",
                     "--plot", str(tmp_path / "fit.png")])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output.strip().splitlines()[-1])
    assert out["n"] == 45 and set(out["baselines"]) == {"mean", "linear", "knn"}
    assert (tmp_path / "fit.png").exists()
    res = run(main, ["evaluate", str(tmp_path / "m.safetensors"), str(path), "--json", "--plot",
                     str(tmp_path / "ev.png")])
    assert res.exit_code == 0, res.output
    ev = json.loads(res.output)
    assert ev["n"] == 300 and ev["translation_error_m"] > 0 and "knn" in ev["baselines"]
    # a dataset of another object
    other = tmp_path / "tri.sqlite"
    explore(load_object("triangle"), 12, other)
    res = run(main, ["evaluate", str(tmp_path / "m.safetensors"), str(other)])
    assert res.exit_code == 2 and "trained for 'box_uniform'" in res.output
    res = run(main, ["evaluate", str(tmp_path / "m.safetensors"), str(other), "--force", "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["n"] == 12
    # bad input: one line, non-zero, nothing written
    for args, msg in [
        (["fit", str(other), "--out", str(tmp_path / "x.safetensors")], "at least 50"),
        (["fit", str(path), "--out", str(tmp_path)], "is a directory"),
        (["fit", str(path), "--out", str(tmp_path / "nodir" / "x.safetensors")], "does not exist"),
        (["fit", str(path), "--out", str(tmp_path / "x.safetensors"), "--hidden", "a,b"], "--hidden"),
        (["evaluate", str(tmp_path), str(path)], "directory"),
    ]:
        res = run(main, args)
        assert res.exit_code == 2 and msg in res.output and "Traceback" not in res.output, (args, res.output)
    assert not (tmp_path / "x.safetensors").exists()


def test_dataset_with_several_objects_is_refused(explored, tmp_path):
    from click.testing import CliRunner

    from pokeplan.cli import main

    path, _, _ = explored
    mixed = tmp_path / "mixed.sqlite"
    mixed.write_bytes(path.read_bytes())
    conn = sqlite3.connect(mixed)
    conn.execute("UPDATE samples SET object_id = 'box_biased' WHERE id % 2 = 0")
    conn.commit()
    conn.close()
    res = CliRunner().invoke(main, ["fit", str(mixed), "--out", str(tmp_path / "m.safetensors")])
    assert res.exit_code == 2 and "mixes objects" in res.output
