"""Push-Net: the published network reproduced, its checkpoints read without running pickle code."""

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

import pokeplan.pushnet as pushnet
from pokeplan.cli import main
from pokeplan.errors import PokeplanError

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "pushnet"
needs_shared = pytest.mark.skipif(not (SHARED / "golden_public.json").exists(),
                                  reason="../shared/pushnet is not beside the project")


@pytest.fixture(scope="module")
def golden():
    g = json.loads((SHARED / "golden_public.json").read_text())
    g["current"] = np.array(Image.open(SHARED / g["mask_current"]))
    g["goal"] = np.array(Image.open(SHARED / g["mask_goal"]))
    return g


def check_golden(net, g, variant):
    actions = np.array(g["actions"])
    steps = g[variant]
    r0 = net.score(g["current"], g["goal"], actions, state=None)
    assert np.max(np.abs(r0.sim - np.array(steps[0]["sim"]))) < 1e-5
    if variant == "push_net":
        assert np.max(np.abs(r0.com - np.array(steps[0]["com"]))) < 1e-5
    else:
        assert r0.com is None
    state = r0.state_after(steps[0]["executed"])
    r1 = net.score(g["goal"], g["goal"], actions, state=state)
    assert np.max(np.abs(r1.sim - np.array(steps[1]["sim"]))) < 1e-5
    if variant == "push_net":
        assert np.max(np.abs(r1.com - np.array(steps[1]["com"]))) < 1e-5


@needs_shared
@pytest.mark.parametrize("variant", ["push_net", "push_net_sim", "push_net_nomem"])
def test_golden_outputs_from_published_and_converted(variant, golden, tmp_path):
    net = pushnet.load(SHARED / f"{variant}.pth.tar")
    assert net.variant == variant
    check_golden(net, golden, variant)
    res = CliRunner().invoke(main, ["pushnet", "import", str(SHARED / f"{variant}.pth.tar"), "--out",
                                    str(tmp_path / "m.safetensors")])
    assert res.exit_code == 0, res.output
    converted = pushnet.load(tmp_path / "m.safetensors")
    assert converted.variant == variant
    check_golden(converted, golden, variant)


@needs_shared
def test_the_lstm_state_matters(golden):
    net = pushnet.load(SHARED / "push_net.pth.tar")
    actions = np.array(golden["actions"])
    fresh = net.score(golden["goal"], golden["goal"], actions)
    after = net.score(golden["goal"], golden["goal"], actions,
                      state=net.score(golden["current"], golden["goal"], actions).state_after(0))
    assert np.max(np.abs(fresh.sim - after.sim)) > 1e-3


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _legacy_file(path, main_object):
    """A file laid out like a legacy torch checkpoint whose main pickle is ``main_object``."""
    with open(path, "wb") as fh:
        for obj in (0x1950A86A20F9469CFC6C, 1001, {"protocol_version": 1001, "little_endian": True}):
            pickle.dump(obj, fh, protocol=2)
        pickle.dump(main_object, fh, protocol=2)
        pickle.dump([], fh, protocol=2)


@pytest.mark.parametrize("where", ["first", "main"])
def test_a_malicious_pickle_is_refused(tmp_path, where):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pth.tar"
    if where == "first":
        evil.write_bytes(pickle.dumps(_Evil(marker), protocol=2))
    else:
        _legacy_file(evil, {"state_dict": {"w": _Evil(marker)}, "arch": "x"})
    with pytest.raises(pushnet.UnsafeCheckpoint, match="posix.system|os.system|nt.system"):
        pushnet.load(evil)
    assert not marker.exists()
    res = CliRunner().invoke(main, ["pushnet", "import", str(evil), "--out", str(tmp_path / "out.safetensors")])
    assert res.exit_code == 2 and "refusing" in res.output and "Traceback" not in res.output
    assert not marker.exists() and not (tmp_path / "out.safetensors").exists()


def test_bad_inputs(tmp_path):
    junk = tmp_path / "junk.pth.tar"
    junk.write_bytes(b"\x80\x02garbage")
    with pytest.raises(PokeplanError):
        pushnet.load(junk)
    with pytest.raises(PokeplanError, match="does not exist"):
        pushnet.load(tmp_path / "missing.pth.tar")


@needs_shared
def test_score_contract_errors(golden):
    net = pushnet.load(SHARED / "push_net_nomem.pth.tar")
    with pytest.raises(PokeplanError, match="106 x 128"):
        net.score(np.zeros((128, 106), np.uint8), golden["goal"], [[0, 0, 1, 1]])
    with pytest.raises(PokeplanError, match=r"shape \(N, 4\)"):
        net.score(golden["current"], golden["goal"], [[0, 0, 1]])
    assert net.score(golden["current"], golden["goal"], [[0, 0, 1, 1]]).state_after(0) is None


# --- masks and actions in our world ---------------------------------------------------------------
from pokeplan import se2  # noqa: E402
from pokeplan.objects import PushBounds, load_object  # noqa: E402
from pokeplan.pushnet.masks import (MaskView, controls_to_pixel_actions, pixel_actions_to_controls,  # noqa: E402
                                    render_mask, sample_actions)


def test_mask_of_a_known_box():
    spec = load_object("box_uniform")  # 10 x 6 cm
    view = MaskView(centre=(0.1, -0.05), scale=0.003)
    m = render_mask(spec, (0.1, -0.05, 0.0), view)
    assert m.shape == (106, 128) and m.dtype == np.uint8 and set(np.unique(m)) == {0, 255}
    ys, xs = np.nonzero(m)
    assert abs(len(xs) - 0.006 / 0.003**2) < 40  # area / pixel area = 667
    assert xs.mean() + 0.5 == pytest.approx(64, abs=0.5) and ys.mean() + 0.5 == pytest.approx(53, abs=0.5)
    assert xs.max() - xs.min() + 1 == pytest.approx(0.10 / 0.003, abs=1.5)  # 33 columns wide
    assert ys.max() - ys.min() + 1 == pytest.approx(0.06 / 0.003, abs=1.5)  # 20 rows tall
    # turned by 90 degrees and moved 3 cm in +y (up, so fewer rows)
    m2 = render_mask(spec, (0.1, -0.02, np.pi / 2), view)
    ys2, xs2 = np.nonzero(m2)
    assert xs2.max() - xs2.min() + 1 == pytest.approx(20, abs=1.5)
    assert ys2.mean() == pytest.approx(ys.mean() - 10, abs=0.5)


def test_pixel_actions_round_trip(rng):
    for name in ("box_biased", "triangle", "hexagon"):
        spec = load_object(name)
        pose = np.array([0.05, -0.02, 2.2])
        view = MaskView(centre=(0.05, -0.02))
        controls = PushBounds().sample(rng, 200)
        actions = controls_to_pixel_actions(spec, pose, controls, view)
        back = pixel_actions_to_controls(spec, pose, actions, view)
        ds = np.abs(se2.wrap_angle(2 * np.pi * (back[:, 0] - controls[:, 0])))
        assert np.max(ds) < 1e-9 and np.allclose(back[:, 1:], controls[:, 1:], atol=1e-9)
        # the start lies outside the object's mask
        mask = render_mask(spec, pose, view)
        starts = np.rint(actions[:, :2]).astype(int)
        assert np.mean(mask[starts[:, 1], starts[:, 0]] == 0) > 0.95


def test_sampled_actions_end_inside_and_start_outside(rng):
    spec = load_object("box_uniform")
    mask = render_mask(spec, (0.0, 0.0, 0.4), MaskView())
    a = sample_actions(mask, 500, rng).astype(int)
    assert np.all(mask[a[:, 3], a[:, 2]] == 255) and np.all(mask[a[:, 1], a[:, 0]] == 0)
    controls = pixel_actions_to_controls(spec, (0.0, 0.0, 0.4), a, MaskView())
    assert np.mean(np.isfinite(controls[:, 0])) > 0.98
    assert np.nanmax(np.abs(controls[:, 1])) < np.pi / 2  # every push moves into the object


@needs_shared
def test_pushnet_policy_reduces_the_distance_to_an_easy_goal():
    import math

    from pokeplan.bench import simulate_run

    net = pushnet.load(SHARED / "push_net.pth.tar")
    goal = (0.15, 0.0, 0.0)
    rec = simulate_run(goal, (0.0, 0.0, 0.0), "box_uniform", "box_uniform", None, "pushnet", "reposition",
                       success_tolerance=(0.03, math.pi), pushnet=net,
                       options=__import__("pokeplan.execute", fromlist=["ExecutionOptions"]).ExecutionOptions(
                           max_pushes=6))
    # the published weights move our quasi-static box little per push (see the issue note), but closer
    assert math.hypot(rec.final_pose[0] - goal[0], rec.final_pose[1] - goal[1]) < 0.15 - 0.01


@needs_shared
def test_pushnet_scorer_in_the_planner():
    from pokeplan.planner import Planner
    from pokeplan.pushnet.policy import PushNetScorer

    net = pushnet.load(SHARED / "push_net.pth.tar")
    planner = Planner("box_uniform")
    scorer = PushNetScorer(net, planner.spec)
    planner = Planner("box_uniform", scorer=scorer, max_iterations=400)
    plan = planner.plan((0, 0, 0), (0.1, 0.0, 0.0), time_limit=60, seed=0)
    assert plan.status == "exact"
    before = scorer.state
    scorer.advance(plan.poses[0], plan.controls[0])
    assert before is None and scorer.state is not None


def test_a_tiny_training_run_decreases_the_loss(tmp_path):
    res = CliRunner().invoke(main, ["pushnet", "collect", "--sequences", "6", "--steps", "4", "--out",
                                    str(tmp_path / "seq.npz"), "--seed", "1"])
    assert res.exit_code == 0, res.output
    from pokeplan.pushnet.training import TrainConfig, evaluate_sim, train

    cfg = TrainConfig(epochs=4, batch=5, pairs=2, learning_rate=3e-3, validation=0.2)
    net, history = train(tmp_path / "seq.npz", tmp_path / "own.safetensors", cfg)
    assert history[-1][1] < history[0][1]
    assert (tmp_path / "own.safetensors.ckpt").exists()
    again = pushnet.load(tmp_path / "own.safetensors")
    assert again.variant == "push_net"
    assert set(evaluate_sim(again, tmp_path / "seq.npz")) == {"transitions", "sim_mae", "spearman_sim_vs_gap"}
    # resume continues from the checkpoint without repeating epochs
    more, hist2 = train(tmp_path / "seq.npz", tmp_path / "own.safetensors", TrainConfig(**{**cfg.__dict__, "epochs": 5}),
                        resume=tmp_path / "own.safetensors.ckpt")
    assert [h[0] for h in hist2] == [0, 1, 2, 3, 4]
