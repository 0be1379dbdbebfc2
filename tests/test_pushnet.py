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
    # the published weights move our quasi-static box little per push, but every push brings it closer
    d = [math.hypot(p[0] - goal[0], p[1] - goal[1]) for p in [rec.start] + [s.observed_pose for s in rec.steps]]
    assert rec.num_pushes == 6 and all(b < a for a, b in zip(d, d[1:]))
    assert d[-1] < d[0] - 0.02  # at least 2 cm of progress in 6 pushes (measured: 2.7 cm)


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
    ev = evaluate_sim(again, tmp_path / "seq.npz")
    assert set(ev) == {"transitions", "sim_mae", "spearman_sim_vs_gap"}
    assert ev["transitions"] == 6 * 4 * 3  # sequences x pushes x target pairs (pairs=3)
    assert np.isfinite(ev["sim_mae"]) and 0 < ev["sim_mae"] < 0.5  # labels lie in [0, 1]
    assert np.isfinite(ev["spearman_sim_vs_gap"]) and -1 <= ev["spearman_sim_vs_gap"] <= 1
    # training fitted the labels: an untrained network of the same shapes is further off
    write_random_network(tmp_path / "untrained.pth.tar", "push_net", seed=4)
    untrained = evaluate_sim(pushnet.load(tmp_path / "untrained.pth.tar"), tmp_path / "seq.npz")
    assert ev["sim_mae"] < untrained["sim_mae"]
    # resume continues from the checkpoint without repeating epochs
    more, hist2 = train(tmp_path / "seq.npz", tmp_path / "own.safetensors", TrainConfig(**{**cfg.__dict__, "epochs": 5}),
                        resume=tmp_path / "own.safetensors.ckpt")
    assert [h[0] for h in hist2] == [0, 1, 2, 3, 4]
    # the device: explicit cpu trains the same; cuda where torch sees no GPU is a one-line error
    import torch

    cpu, hist_cpu = train(tmp_path / "seq.npz", tmp_path / "cpu.safetensors",
                          TrainConfig(**{**cfg.__dict__, "device": "cpu"}))
    assert hist_cpu == history
    if not torch.cuda.is_available():
        res = CliRunner().invoke(main, ["pushnet", "train", str(tmp_path / "seq.npz"), "--out",
                                        str(tmp_path / "gpu.safetensors"), "--epochs", "1", "--device", "cuda"])
        assert res.exit_code != 0 and "sees no GPU" in res.output and "Traceback" not in res.output


# --- every Push-Net code path on random weights of the published shapes (no ../shared needed) ----------
from pushnet_fixtures import write_random_network  # noqa: E402

VARIANTS = ("push_net", "push_net_sim", "push_net_nomem")


@pytest.fixture(scope="module")
def random_nets(tmp_path_factory):
    """Each variant as a legacy checkpoint of random weights (written by the test) and its conversion."""
    d = tmp_path_factory.mktemp("random_pushnet")
    out = {}
    for i, variant in enumerate(VARIANTS):
        write_random_network(d / f"{variant}.pth.tar", variant, seed=10 + i)
        legacy = pushnet.load(d / f"{variant}.pth.tar")
        converted = pushnet.convert(d / f"{variant}.pth.tar", d / f"{variant}.safetensors")
        out[variant] = (legacy, pushnet.load(d / f"{variant}.safetensors"), converted, d)
    return out


@pytest.fixture(scope="module")
def masks_and_actions():
    spec = load_object("box_uniform")
    view = MaskView(centre=(0.0, 0.0))
    cur = render_mask(spec, (0.0, 0.0, 0.0), view)
    goal = render_mask(spec, (0.025, 0.0, np.radians(5)), view)
    actions = sample_actions(cur, 40, np.random.default_rng(0))
    return cur, goal, actions


@pytest.mark.parametrize("variant", VARIANTS)
def test_random_network_scores_states_and_converted_file_agree(variant, random_nets, masks_and_actions):
    legacy, converted, returned, _ = random_nets[variant]
    cur, goal, actions = masks_and_actions
    assert legacy.variant == converted.variant == returned.variant == variant
    r = legacy.score(cur, goal, actions)
    assert r.sim.shape == (40, 3) and np.all(np.isfinite(r.sim))
    assert (r.com is not None) == (variant == "push_net") == legacy.has_com
    if r.com is not None:
        assert r.com.shape == (40, 2) and np.all(np.isfinite(r.com))
    assert np.ptp(r.sim, axis=0).min() > 0  # the candidates are told apart
    # the converted file is the same network: identical outputs and states
    rc = converted.score(cur, goal, actions)
    assert np.array_equal(rc.sim, r.sim) and (r.com is None or np.array_equal(rc.com, r.com))
    # each candidate is scored on its own: a subset (in another order) gives the same rows
    sub = [7, 3, 31]
    rs = legacy.score(cur, goal, actions[sub])
    assert np.allclose(rs.sim, r.sim[sub], atol=1e-6)
    if variant == "push_net_nomem":
        assert r.state_after(5) is None
        # no memory: the same masks give the same scores whatever came before
        assert np.array_equal(legacy.score(goal, goal, actions).sim, legacy.score(goal, goal, actions, None).sim)
        return
    # the state after candidate i is the state candidate i alone leaves
    h, c = r.state_after(5)
    h1, c1 = legacy.score(cur, goal, actions[5:6]).state_after(0)
    assert h.shape == c.shape == (1, 1, 80) or h.shape[-1] == 80
    assert np.allclose(h.numpy(), h1.numpy(), atol=1e-6) and np.allclose(c.numpy(), c1.numpy(), atol=1e-6)
    assert not np.allclose(h.numpy(), r.state_after(6)[0].numpy())
    # the memory matters: the next step scores differently from a fresh start, identically in both files
    after = legacy.score(goal, goal, actions, state=r.state_after(5))
    fresh = legacy.score(goal, goal, actions)
    assert np.max(np.abs(after.sim - fresh.sim)) > 1e-6
    after_c = converted.score(goal, goal, actions, state=rc.state_after(5))
    assert np.array_equal(after_c.sim, after.sim)
    # the state is copied out: scoring on from it does not change it
    st = r.state_after(5)
    before = st[0].clone()
    legacy.score(goal, goal, actions, state=st)
    assert np.array_equal(st[0].numpy(), before.numpy())


def test_random_network_score_contract_errors(random_nets, masks_and_actions):
    net = random_nets["push_net"][0]
    cur, goal, _ = masks_and_actions
    with pytest.raises(PokeplanError, match="106 x 128"):
        net.score(np.zeros((128, 106), np.uint8), goal, [[0, 0, 1, 1]])
    with pytest.raises(PokeplanError, match=r"shape \(N, 4\)"):
        net.score(cur, goal, [[0, 0, 1]])
    with pytest.raises(PokeplanError, match="state must be None"):
        net.score(cur, goal, [[0, 0, 1, 1]], state=("h", "c"))
    with pytest.raises(PokeplanError, match="values 0..255"):
        net.score(cur * 2.0, goal, [[0, 0, 1, 1]])


def test_random_network_cli_import_writes_the_same_weights(random_nets, tmp_path):
    legacy, _, _, d = random_nets["push_net_sim"]
    res = CliRunner().invoke(main, ["pushnet", "import", str(d / "push_net_sim.pth.tar"), "--out",
                                    str(tmp_path / "cli.safetensors")])
    assert res.exit_code == 0, res.output
    back = pushnet.load(tmp_path / "cli.safetensors")
    assert back.variant == "push_net_sim" and back.meta["arch"].endswith("_sim")
    assert set(back._state_dict) == set(legacy._state_dict)
    assert all(np.array_equal(back._state_dict[k], legacy._state_dict[k]) for k in legacy._state_dict)


class _Recording:
    """A Push-Net that records every score call (the inputs and the result)."""

    def __init__(self, net):
        self.net, self.variant, self.calls = net, net.variant, []

    def score(self, cur, goal, actions, state=None):
        res = self.net.score(cur, goal, actions, state)
        self.calls.append((np.array(actions), state, res))
        return res


@pytest.mark.parametrize("task", ["both", "reposition", "reorient"])
def test_the_policy_executes_the_candidate_with_the_smallest_task_sim(task, random_nets):
    from pokeplan.pushnet.policy import PushNetPolicy, intermediate_target

    spec = load_object("box_uniform")
    rec = _Recording(random_nets["push_net"][0])
    policy = PushNetPolicy(rec, spec, task=task, candidates=120, batch=50, seed=1)
    dims = {"both": [0, 1, 2], "reposition": [1, 2], "reorient": [0]}[task]
    pose, goal = np.array([0.0, 0.0, 0.0]), (0.2, 0.1, 1.0)
    prev_state = None
    for step in range(2):
        rec.calls.clear()
        push, target = policy.next_push(pose, goal)
        assert np.allclose(target, intermediate_target(pose, goal, task))
        assert len(rec.calls) >= 2  # candidates scored in batches of 50 ...
        assert all(len(a) <= 50 for a, _, _ in rec.calls)
        states = [s for _, s, _ in rec.calls]  # ... all from the same, fixed LSTM state
        assert all(s is prev_state for s in states)  # None at the first step
        assert (prev_state is None) == (step == 0)
        # the executed push is the overall best candidate for the task's dimensions
        scores = np.concatenate([r.sim[:, dims].sum(axis=1) for _, _, r in rec.calls])
        actions = np.concatenate([a for a, _, _ in rec.calls])
        best = int(np.argmin(scores))
        view = MaskView((float(pose[0]), float(pose[1])))
        expected = pixel_actions_to_controls(spec, pose, actions[best:best + 1], view)[0]
        assert np.allclose(push.control, expected)
        # the LSTM state advanced with that candidate
        offsets = np.cumsum([0] + [len(a) for a, _, _ in rec.calls])
        b = int(np.searchsorted(offsets, best, side="right") - 1)
        h, c = rec.calls[b][2].state_after(best - offsets[b])
        assert np.array_equal(policy.state[0].numpy(), h.numpy()) and np.array_equal(policy.state[1].numpy(), c.numpy())
        prev_state = policy.state
        pose = pose + np.array([0.01, 0.0, 0.02])


def test_the_policy_and_the_scorer_run_closed_loop_on_random_weights(random_nets):
    """The greedy policy and the Kayser planner with Push-Net ranking run end to end (a random
    network promises no progress, only well-formed pushes)."""
    import math

    from pokeplan.bench import simulate_run
    from pokeplan.execute import ExecutionOptions
    from pokeplan.pushnet.policy import PushNetScorer

    net = random_nets["push_net"][0]
    rec = simulate_run((0.1, 0.0, 0.0), (0.0, 0.0, 0.0), "box_uniform", "box_uniform", None, "pushnet", "reposition",
                       success_tolerance=(0.02, math.pi), pushnet=net, options=ExecutionOptions(max_pushes=2))
    assert rec.num_pushes == 2 and np.all(np.isfinite(rec.final_pose))
    moved = np.hypot(rec.final_pose[0], rec.final_pose[1])
    assert moved > 1e-3  # the pushes touched the object
    # in the planner's extension the child is the candidate the scorer ranks lowest (no contact
    # penalty, the free table: every candidate is valid)
    from pokeplan.collision import CollisionChecker
    from pokeplan.scene import Scene
    from pokeplan.search import GoalRegion, PlannerOptions, SearchProblem, Tree
    from pokeplan.search.extend import Extender

    spec = load_object("box_uniform")
    scorer = PushNetScorer(net, spec)
    seen = []
    original = scorer.rank
    scorer.rank = lambda pose, target, controls: seen.append((np.array(controls), original(pose, target, controls))) \
        or seen[-1][1]
    o = PlannerOptions(scorer=scorer, contact_weight=0.0, k=16)
    pr = SearchProblem(planner_model(), spec, CollisionChecker(Scene(), spec, o.pusher_radius, o.clearance),
                       (0.0, 0.0, 0.0), GoalRegion((0.2, 0.0, 0.0)), o)
    tree = Tree(pr.start, pr.incoming_control, pr.incoming_end)
    ext = Extender(pr, np.random.default_rng(0))
    for target in ((0.2, 0.0, 0.0), (0.0, 0.2, 1.0), (-0.2, -0.1, -1.0)):
        child = ext.extend(tree, 0, target)
        controls, ranks = seen[-1]
        assert child > 0 and ranks.shape == (16,) and np.all(np.isfinite(ranks))
        assert np.array_equal(tree.controls[child], controls[np.argmin(ranks)])
    assert scorer.state is None
    scorer.advance((0.0, 0.0, 0.0), tree.controls[1])
    assert scorer.state is not None and scorer.state[0].shape[-1] == 80


def planner_model():
    from pokeplan.model import load_model

    return load_model("box_uniform")
