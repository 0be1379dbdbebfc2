"""An object's symmetries (pokeplan.symmetry) and training on the images of its pushes."""

import math
from dataclasses import replace

import numpy as np
import pytest

from pokeplan import se2
from pokeplan.composite import fit_model
from pokeplan.errors import InvalidArgument, InvalidArgumentType
from pokeplan.model import ModelConfig
from pokeplan.objects import PushBounds, load_object
from pokeplan.physics import QuasiStaticModel
from pokeplan.symmetry import Symmetry, augment, object_symmetries


def pushes(spec, n, seed):
    return spec.features(PushBounds().sample(np.random.default_rng(seed), n))


def names(spec):
    return [g.describe() for g in object_symmetries(spec)]


def test_the_symmetries_of_the_builtin_objects():
    assert names(load_object("box_uniform")) == ["reflection about the axis at 0.0°",
                                                 "reflection about the axis at 90.0°", "rotation by 180.0°"]
    hexagon = object_symmetries(load_object("hexagon"))
    assert len(hexagon) == 11 and sum(g.kind == "rotation" for g in hexagon) == 5
    assert names(load_object("triangle")) == []  # a right-angled triangle has none
    assert names(load_object("box_biased")) == []  # its centre of mass is off both axes


def test_a_symmetry_must_fix_the_centre_of_mass():
    box = load_object("box_uniform")
    assert names(replace(box, com_offset=(0.01, 0.0))) == ["reflection about the axis at 0.0°"]
    assert names(replace(box, com_offset=(0.0, 0.01))) == ["reflection about the axis at 90.0°"]


@pytest.mark.parametrize("name", ["box_uniform", "hexagon"])
def test_the_physics_model_is_equivariant_under_every_symmetry(name):
    """The analytic model knows nothing of symmetries: its prediction for the image of a push is the
    image of its prediction, which checks every rule of the mapping (contact, normal, push angle, turn)."""
    spec = load_object(name)
    model = QuasiStaticModel(spec.contour)
    f = pushes(spec, 64, 0)
    y = model.predict(f)
    assert np.abs(y[:, 2]).max() > 0.05  # pushes that turn the object, so the sign of the turn is tested
    for g in object_symmetries(spec):
        fg, yg = g.apply(f, y)
        np.testing.assert_allclose(model.predict(fg), yg, atol=2e-6, err_msg=g.describe())


def test_augment_maps_every_push_under_every_symmetry_and_keeps_the_originals_apart():
    spec = load_object("box_uniform")
    f = pushes(spec, 10, 1)
    y = QuasiStaticModel(spec.contour).predict(f)
    syms = object_symmetries(spec)
    fa, ya = augment(f, y, syms)
    assert fa.shape == (30, 5) and ya.shape == (30, 3)
    mirror = syms[0]  # about the x axis: y, alpha, beta and the turn change sign
    np.testing.assert_allclose(fa[:10, [0, 4]], f[:, [0, 4]])
    np.testing.assert_allclose(fa[:10, 1], -f[:, 1])
    np.testing.assert_allclose(fa[:10, 3], -f[:, 3])
    np.testing.assert_allclose(ya[:10, 2], -y[:, 2])
    twice, _ = mirror.apply(*mirror.apply(f, y))
    np.testing.assert_allclose(twice[:, [0, 1, 3, 4]], f[:, [0, 1, 3, 4]], atol=1e-12)  # a reflection undoes itself
    np.testing.assert_allclose(se2.angle_difference(twice[:, 2], f[:, 2]), 0.0, atol=1e-12)
    assert augment(f, y, [])[0].shape == (0, 5)
    with pytest.raises(InvalidArgument, match="Symmetry objects"):
        augment(f, y, ["mirror"])
    assert math.isclose(Symmetry("rotation", math.pi).map_points([[1.0, 0.0]])[0, 0], -1.0)


def test_a_symmetric_fit_trains_on_the_images_and_learns_an_equivariant_model():
    """Fitted on 150 pushes of a box (outcomes from the analytic model), the network trained also on
    the images predicts the mirror of a push as the mirror of its prediction far better than one
    trained on the pushes alone; validation and test are explored pushes only."""
    spec = load_object("box_uniform")
    truth = QuasiStaticModel(spec.contour)
    f = pushes(spec, 150, 2)
    y = truth.predict(f)
    config = ModelConfig(max_epochs=150, patience=150)
    plain = fit_model(f, y, "mlp", spec, config, seed=0)
    sym = fit_model(f, y, "mlp", spec, config, seed=0, symmetric=True)
    split = sym.model.meta["split"]
    assert split["train_explored"] == plain.model.meta["split"]["train"]
    assert split["train"] == 4 * split["train_explored"]
    assert split["test"] == plain.model.meta["split"]["test"] and len(sym.test_targets) == split["test"]
    assert sym.model.meta["symmetries"] == names(spec) and "symmetries" not in plain.model.meta

    test = pushes(spec, 300, 3)

    def asymmetry(model):
        err = 0.0
        for g in object_symmetries(spec):
            fg, pg = g.apply(test, model.predict(test))
            err += float(np.mean(np.abs(model.predict(fg) - pg)[:, :2]))
        return err

    assert asymmetry(sym.model) < 0.5 * asymmetry(plain.model)


def test_symmetric_needs_the_object_and_a_flag():
    f = pushes(load_object("box_uniform"), 20, 0)
    with pytest.raises(InvalidArgument, match="needs the object"):
        fit_model(f, f[:, :3], "mlp", None, symmetric=True)
    with pytest.raises(InvalidArgumentType, match="symmetric must be True or False"):
        fit_model(f, f[:, :3], "mlp", load_object("box_uniform"), symmetric="yes")


def test_fit_symmetric_through_the_cli_says_which_symmetries_it_used(tmp_path):
    """A small dataset of the box (outcomes from the analytic model, in a real SQLite file) fitted with
    --symmetric names the box's three symmetries; the right triangle's has none and says so."""
    from click.testing import CliRunner

    from pokeplan.cli import main
    from pokeplan.dataset import Dataset, Sample
    from pokeplan.model import load_model

    for name, expected in (("box_uniform", "3 images of each training push"), ("triangle", "symmetries: none")):
        spec = load_object(name)
        f = pushes(spec, 60, 4)
        y = QuasiStaticModel(spec.contour).predict(f)
        data, out = tmp_path / f"{name}.sqlite", tmp_path / f"{name}.safetensors"
        with Dataset.create(data, spec) as ds:
            run = ds.begin_run(0, 1, len(f), {})
            for k, (fi, yi) in enumerate(zip(f, y)):
                ds.append(run, Sample(0, k, 0, 0.0, fi, yi, np.zeros(3), yi, False, 0.0))
            ds.end_run(run, "complete")
        res = CliRunner().invoke(main, ["fit", str(data), "--out", str(out), "--symmetric", "--epochs", "20"])
        assert res.exit_code == 0, res.output
        assert expected in res.output
        assert load_model(str(out)).meta["symmetries"] == names(spec)

