"""Push-Net's full protocol: 24 prisms, 5 centres of mass x 4 orientations x N repeats, std over repeats."""

import numpy as np
import pytest

from pathlib import Path

from pokeplan.errors import InvalidArgument
from pokeplan.protocol import ORIENTATIONS, PAPER, protocol_object, protocol_objects, protocol_trials, run_protocol
from pokeplan.protocol import summarise

WORLD = f"{Path(__file__).with_name('kinematic_world.py')}:make_world"


def test_the_test_set_is_12_polygons_and_12_ellipses():
    objs = protocol_objects()
    assert len(objs) == 24 and len({o.name for o in objs}) == 24
    assert sum(o.name.startswith("pn_polygon") for o in objs) == 12
    assert all(0.02 <= o.contour.radius <= 0.08 for o in objs)
    assert protocol_objects()[3].contour.vertices.tolist() == objs[3].contour.vertices.tolist()  # fixed
    with pytest.raises(InvalidArgument, match="unknown protocol object"):
        protocol_object("pn_star_01")


def test_the_trials_have_the_5_x_4_x_n_structure():
    trials = protocol_trials(["pn_polygon_02", "pn_ellipse_05"], tasks=("both",), repeats=3, seed=1)
    assert len(trials) == 2 * 5 * 4 * 3
    for name in ("pn_polygon_02", "pn_ellipse_05"):
        mine = [t for t in trials if t.object == name]
        assert {(t.com_index, t.orientation_index, t.repeat) for t in mine} == {
            (c, o, r) for c in range(5) for o in range(4) for r in range(3)}
        coms = {t.com_index: t.com for t in mine}
        assert coms[0] == (0.0, 0.0) and len(set(coms.values())) == 5
        spec = protocol_object(name)
        assert all(spec.contour.contains(np.array([c]), margin=0.005)[0] for c in coms.values())
        assert {t.start[2] for t in mine} == set(ORIENTATIONS)
    # the goals depend on the repeat only, never on the object
    goals = {(t.repeat, t.object): t.goal[:2] for t in trials}
    assert all(goals[(r, "pn_polygon_02")] == goals[(r, "pn_ellipse_05")] for r in range(3))
    assert trials == protocol_trials(["pn_polygon_02", "pn_ellipse_05"], tasks=("both",), repeats=3, seed=1)


def test_a_run_summarises_with_the_std_over_repeats():
    trials = protocol_trials(["pn_ellipse_03"], tasks=("reposition",), repeats=2, seed=0)
    rows = run_protocol(trials, "grp", world=WORLD)
    assert len(rows) == 40 and all(r["reason"] in ("goal_reached", "budget") for r in rows)
    s = summarise(rows)["grp"]
    assert s["all"]["n"] == 40 and s["all"]["repeats"] == 2
    per_repeat = [100 * np.mean([r["success"] for r in rows if r["repeat"] == k]) for k in (0, 1)]
    assert s["all"]["success_pct"] == pytest.approx(np.mean(per_repeat))
    assert s["all"]["success_std"] == pytest.approx(np.std(per_repeat))
    assert s["objects"]["pn_ellipse_03"]["n"] == 40
    assert PAPER["Push-Net"] == (97.88, 9.05)
    assert run_protocol(trials[:6], "grp", world=WORLD, workers=2) == rows[:6]  # processes change nothing
    with pytest.raises(InvalidArgument, match="models_dir is needed"):
        run_protocol(trials[:1], "kayser")


def test_bench_protocol_pushnet_through_the_cli(tmp_path):
    from click.testing import CliRunner

    from pokeplan.cli import main

    res = CliRunner().invoke(main, ["bench", "--protocol", "pushnet", "--objects", "pn_polygon_01", "--tasks",
                                    "reposition", "--policies", "grp", "--repeats", "1", "--world", WORLD,
                                    "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    text = (tmp_path / "protocol_tables.md").read_text()
    assert "| pn_polygon_01 |" in text and "| **all** |" in text and "Push-Net 97.88 % / 9.05 steps" in text
    assert "(n=20)" in text and "1 repeats" in text
    rows = (tmp_path / "protocol_rows.jsonl").read_text().splitlines()
    assert len(rows) == 20
    # a second call resumes: every row is there, nothing runs again, the table is the same
    res = CliRunner().invoke(main, ["bench", "--protocol", "pushnet", "--objects", "pn_polygon_01", "--tasks",
                                    "reposition", "--policies", "grp", "--repeats", "1", "--world", WORLD,
                                    "--out", str(tmp_path)])
    assert res.exit_code == 0 and (tmp_path / "protocol_rows.jsonl").read_text().splitlines() == rows
    assert (tmp_path / "protocol_tables.md").read_text() == text
    # rows of other settings are never mixed in: another seed is a one-line error, the rows stay
    res = CliRunner().invoke(main, ["bench", "--protocol", "pushnet", "--objects", "pn_polygon_01", "--tasks",
                                    "reposition", "--policies", "grp", "--repeats", "1", "--world", WORLD,
                                    "--seed", "1", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "holds rows made with other settings (seed 0 there, 1 now)" in res.stderr
    assert (tmp_path / "protocol_rows.jsonl").read_text().splitlines() == rows
    res = CliRunner().invoke(main, ["bench", "--protocol", "pushnet", "--objects", "pn_polygon_01", "--policies",
                                    "kayser", "--repeats", "1", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--models-dir is needed" in res.stderr


def test_the_optimiser_budget_reaches_only_the_optimising_policies(tmp_path):
    from click.testing import CliRunner

    from pokeplan.bench import run_options
    from pokeplan.cli import main

    assert run_options("kayser_opt_all", 25, True, 150).optimize_iterations == 150
    assert run_options("kayser", 25, True, 150).optimize_iterations is None
    assert run_options("grp", 25, True, None).adapt is False
    res = CliRunner().invoke(main, ["bench", "--protocol", "pushnet", "--objects", "pn_polygon_01", "--policies", "grp",
                                    "--optimize-iterations", "50", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "needs an optimising policy" in res.stderr
    res = CliRunner().invoke(main, ["bench", "--protocol", "pushnet", "--policies", "kayser_opt_all",
                                    "--optimize-iterations", "0", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--optimize-iterations must be at least 1" in res.stderr
    assert not list(tmp_path.iterdir())  # nothing was written

