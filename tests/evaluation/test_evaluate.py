"""Shortest-path reference, per-episode metrics on hand-made paths, scenario parsing."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxnav.evaluation import evaluate
from jaxnav.maps import scenarios, shortest

S2 = math.sqrt(2)


def grid(text):
    return np.array([[c == "#" for c in r.strip()] for r in text.strip().splitlines()])


def test_shortest_hand_cases():
    open5 = grid(".....\n.....\n.....\n.....\n.....")
    assert shortest.shortest_length(open5, (0, 0), (4, 4)) == pytest.approx(4 * S2)
    assert shortest.shortest_length(open5, (0, 0), (1, 4)) == pytest.approx(S2 + 3)
    wall = grid("..#..\n..#..\n..#..\n..#..\n.....")
    # around the wall's bottom end, never cutting its corner (no diagonal (3,1)->(4,2) past (3,2)):
    # (0,0) -> (4,1): octile S2 + 3; (4,1) -> (4,3): 2; (4,3) -> (0,4): S2 + 3; total 8 + 2 S2
    assert shortest.shortest_length(wall, (0, 0), (0, 4)) == pytest.approx(8 + 2 * S2)
    corner = grid("#.\n.#")
    # (0,1) and (1,0) touch only through a corner between two blocked cells: unreachable
    assert shortest.shortest_length(np.pad(corner, ((0, 0), (0, 0))), (0, 1), (1, 0)) == math.inf


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_astar_matches_relaxation(seed):
    rng = np.random.default_rng(seed)
    blocked = rng.random((9, 11)) < 0.3
    free = np.argwhere(~blocked)
    if len(free) < 2:
        return
    goal = tuple(free[rng.integers(len(free))])
    field = shortest.distance_field(blocked, goal)
    for s in free[rng.choice(len(free), size=min(8, len(free)), replace=False)]:
        assert shortest.shortest_length(blocked, tuple(s), goal) == pytest.approx(field[tuple(s)])


OPEN = np.zeros((20, 20), dtype=bool)


def test_metrics_straight_path():
    # 10 steps of 1 cell to the right from (10.5, 2.5): length 10, no turns, clearance of row 10.5 is 9.5 from
    # the top and bottom borders but 2.5 from the left one at the start (capped at 8 elsewhere)
    path = np.stack([np.full(11, 10.5), 2.5 + np.arange(11)], axis=1)[:, None, :]
    m = evaluate.episode_metrics(OPEN, path, np.array([10]), np.array([True]), np.array([0]), np.array([10.0]))
    assert m["length_ratio"][0] == pytest.approx(1.0)
    # stopped 0.8 short of the goal (inside the goal radius): the gap counts, (10 + 0.8) / 10
    m = evaluate.episode_metrics(OPEN, path, np.array([10]), np.array([True]), np.array([0]), np.array([10.0]),
                                 goals=np.array([[10.5, 13.3]]))
    assert m["length_ratio"][0] == pytest.approx(1.08)
    assert m["smoothness"][0] == pytest.approx(0.0)
    assert m["min_clearance"][0] == pytest.approx(2.5)
    assert m["steps"][0] == 10 and m["success"][0] == 1 and m["contact"][0] == 0


def test_metrics_one_turn():
    # right 4 steps, then down 4 steps: one 90 degree turn over 7 heading changes -> (pi/2) / 7
    right = np.stack([np.full(5, 5.5), 5.5 + np.arange(5)], axis=1)
    down = np.stack([5.5 + np.arange(1, 5), np.full(4, 9.5)], axis=1)
    path = np.concatenate([right, down])[:, None, :]
    m = evaluate.episode_metrics(OPEN, path, np.array([8]), np.array([True]), np.array([2]), np.array([4 * S2]))
    assert m["smoothness"][0] == pytest.approx((math.pi / 2) / 7)
    assert m["length_ratio"][0] == pytest.approx(8 / (4 * S2))
    assert m["contact"][0] == pytest.approx(2 / 8)


def test_metrics_of_a_batch_are_each_episodes_own():
    """Episodes of different lengths in one batch [T+1, n, 2] (padded past their ends with points on the
    border): each gets the metrics it gets alone. They alternate between rows near the border and rows
    far from it, so a point counted in the wrong episode changes its clearance."""
    rng = np.random.default_rng(0)
    rows, lengths = [1.5, 10.5, 2.5, 9.5, 3.5], np.array([3, 12, 1, 7, 5])
    paths = np.zeros((13, 5, 2))  # padding: the corner, clearance 0
    for k, (r, n) in enumerate(zip(rows, lengths)):
        paths[: n + 1, k] = np.stack([np.full(n + 1, r) + 0.3 * rng.random(n + 1), 6 + 8 * rng.random(n + 1)], 1)
    success, contacts = np.array([True, False, True, True, False]), np.array([0, 3, 1, 2, 0])
    ref, goals = np.array([2.0, 5.0, 1.0, 6.0, 3.0]), 6 + 8 * rng.random((5, 2))
    batch = evaluate.episode_metrics(OPEN, paths, lengths, success, contacts, ref, goals)
    assert len(set(np.round(batch["min_clearance"], 6))) == 5
    for k in range(5):
        one = evaluate.episode_metrics(OPEN, paths[:, k:k + 1], lengths[k:k + 1], success[k:k + 1],
                                       contacts[k:k + 1], ref[k:k + 1], goals[k:k + 1])
        for name, v in one.items():
            np.testing.assert_array_equal(batch[name][k], v[0], err_msg=f"{name} of episode {k}")


def test_metrics_failed_episode():
    blocked = OPEN.copy()
    blocked[5, 8] = True
    path = np.tile(np.array([[5.5, 7.9]]), (6, 1))[:, None, :]  # stuck against the blocked cell's face
    m = evaluate.episode_metrics(blocked, path, np.array([5]), np.array([False]), np.array([5]), np.array([3.0]))
    assert m["timeout"][0] == 1 and m["success"][0] == 0
    assert math.isnan(m["length_ratio"][0]) and math.isnan(m["steps"][0])
    assert m["min_clearance"][0] == pytest.approx(0.1, abs=1e-9)
    assert m["contact"][0] == 1.0
    s = evaluate.summarise(m)
    assert s["success"]["mean"] == 0.0 and s["length_ratio"]["n"] == 0


def test_a_timeout_that_stands_still_at_its_end_is_stalled():
    # 150 steps each: stands still after 40 (timeout), paces 0.5 a step back and forth (timeout), creeps 0.009
    # a step (timeout, 0.9 cells in its last 100 steps), stands still after 40 having arrived (success), and
    # after a hit (collision)
    t = np.arange(151, dtype=float)
    rows = [np.minimum(t, 40) * 0.1, 5 + 0.5 * (t % 2), t * 0.009, np.minimum(t, 40) * 0.1, np.minimum(t, 40) * 0.1]
    paths = np.stack([np.stack([2 + r, np.full_like(r, 3.0)], 1) for r in rows], 1)  # [151, 5, 2]
    n = paths.shape[1]
    m = evaluate.episode_metrics(OPEN, paths, np.full(n, 150), np.array([0, 0, 0, 1, 0], bool), np.zeros(n),
                                 np.full(n, 10.0), collided=np.array([0, 0, 0, 0, 1], bool))
    np.testing.assert_array_equal(m["stalled"], [1.0, 0.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(m["timeout"], [1.0, 1.0, 1.0, 0.0, 0.0])


def test_scen_and_csv(tmp_path):
    blocked = np.zeros((12, 15), dtype=bool)
    blocked[3, 4] = True
    scen = tmp_path / "a.scen"
    scen.write_text("version 1\n0\tm.map\t15\t12\t1\t2\t10\t11\t12.5\n1\tm.map\t15\t12\t0\t0\t14\t0\t14\n")
    np.testing.assert_array_equal(scenarios.load(str(scen), blocked), [[2, 1, 11, 10], [0, 0, 0, 14]])
    csvf = tmp_path / "a.csv"
    csvf.write_text("start_row,start_col,goal_row,goal_col\n1,1,10,13\n")
    np.testing.assert_array_equal(scenarios.load(str(csvf), blocked), [[1, 1, 10, 13]])
    wrong = tmp_path / "w.scen"
    wrong.write_text("version 1\n0\tm.map\t16\t12\t1\t2\t10\t11\t12.5\n")
    with pytest.raises(scenarios.ScenarioError, match="16x12"):
        scenarios.load(str(wrong), blocked)
    on_wall = tmp_path / "b.csv"
    on_wall.write_text("3,4,1,1\n")
    with pytest.raises(scenarios.ScenarioError, match="blocked"):
        scenarios.load(str(on_wall), blocked)
    outside = tmp_path / "c.csv"
    outside.write_text("3,40,1,1\n")
    with pytest.raises(scenarios.ScenarioError, match="outside"):
        scenarios.load(str(outside), blocked)


def test_results_table_shows_baselines_as_single_values():
    from jaxnav.studies import experiments
    row = lambda s, c: {"success": {"mean": s}, "collision": {"mean": c}, "length_ratio": {"mean": 1.0},
                        "contact": {"mean": 0.0}, "min_clearance": {"mean": 1.0}, "smoothness": {"mean": 0.1},
                        "steps": {"mean": 40.0}}
    results = {"learned": {"m.png, 8 obstacles": [row(0.99, 0.01), row(0.97, 0.03)]},
               "follow": {"m.png, 8 obstacles": [row(0.8, 0.2)]}}
    decision = {"learned": {"m.png, 8 obstacles": 3.9}, "follow": {"m.png, 8 obstacles": 0.12}}
    lines = experiments.results_table(results, decision, with_collisions=True).splitlines()
    assert lines[0].startswith("| variant | map | success | collision |")
    assert lines[0].endswith("decision (ms, all episodes) |")
    assert "| learned | m.png, 8 obstacles | 98.0% ± 1.0% | 2.0% ± 1.0% |" in lines[2]  # mean ± std over seeds
    assert lines[3].startswith("| follow | m.png, 8 obstacles | 80.0% | 20.0% |") and lines[3].endswith("| 0.12 |")
    # results stored before the collision metric existed show a dash, not a crash
    old = {"learned": {"m.png": [{k: v for k, v in row(0.9, 0.0).items() if k != "collision"}]}}
    assert "| — |" in experiments.results_table(old, with_collisions=True)


def test_a_run_at_some_densities_keeps_every_other_setting_in_the_table_order():
    """`--baselines-only --densities 48` drops (to evaluate again) only the baselines' 48-obstacle cells;
    a variant's row keeps all of its cells; the new cells take their places map by map."""
    from jaxnav.studies import experiments as ex
    keys = ex.setting_keys("obstacles", (48,))
    assert keys == [f"{m}, 48 obstacles" for m in ex.HELDOUT]
    clutter, rooms = (ex.map_key(m, k) for m, k in ((ex.HELDOUT[0], 8), (ex.HELDOUT[1], 8)))
    saved = {ex.DENSE: {clutter: "d", keys[0]: "d48"}, ex.REPLAN: {clutter: "r", keys[0]: "old r48"},
             ex.LOCAL: {keys[0]: "old l48"}}
    kept = ex.kept_cells(saved, ex.redone_rows(saved, "obstacles", None), keys)
    assert kept == {ex.DENSE: {clutter: "d", keys[0]: "d48"}, ex.REPLAN: {clutter: "r"}}  # LOCAL had only 48s
    kept[ex.REPLAN].update({keys[1]: "r48 rooms", keys[0]: "r48", rooms: "r rooms"})  # as evaluate_all adds them
    assert list(ex.ordered(kept, "obstacles")[ex.REPLAN]) == [clutter, keys[0], rooms, keys[1]]
    assert ex.chosen_densities("obstacles", "48,8") == (48, 8) and ex.chosen_densities("obstacles", "") == ()
    assert ex.scenes("obstacles") == [8, 24, 48] and ex.scenes("guidance") == [None]



def test_the_moving_disc_studies_evaluate_every_row_under_their_discs_with_pictures_of_their_own(monkeypatch):
    """The wandering, tumbling and stopping studies compare the 24-disc agent (trained on straight
    courses) with one trained on wandering discs (and one on tumbling discs, and one on stop-and-go
    discs), every row under the same wandering (tumbling, stop-and-go) discs whatever a run trained on
    (the obstacles study: straight courses); their pictures do not overwrite the obstacles study's
    pictures of the same agent."""
    from jaxnav.config import PAPER, TrainConfig
    from jaxnav.evaluation import evaluate
    from jaxnav.studies import experiments as ex
    scenes = []
    fake = lambda loaded, name, n, max_steps, seed, scene, **kw: scenes.append(scene) or evaluate.Evaluation(
        name, scene.guidance, "follow", [{"success": {"mean": 1.0}}], [], 1.0, [], None, None)
    monkeypatch.setattr(evaluate, "on_map", fake)
    wander_run = ex.STUDIES["wandering"][ex.WANDER]  # its config: scenes default to its wandering
    loaded = type("Loaded", (), {"config": TrainConfig(**wander_run)})()
    for study in ("wandering", "tumbling", "stopping", "obstacles"):
        ex.evaluate_all(study, "row", loaded, "policy", "geodesic", 4, "", {}, {}, "wander", pictures=False)
    courses = [(s.discs.count, s.discs.turn, s.discs.tumble, s.discs.stop) for s in scenes]
    wandering, tumbling = [(8, 0.5, 0.0, 0.0), (24, 0.5, 0.0, 0.0)] * 5, [(8, 0.0, 0.1, 0.0), (24, 0.0, 0.1, 0.0)] * 5
    stopping = [(8, 0.0, 0.0, 0.1), (24, 0.0, 0.0, 0.1)] * 5  # map by map
    assert courses == wandering + tumbling + stopping + [(8, 0.0, 0.0, 0.0), (24, 0.0, 0.0, 0.0), (48, 0.0, 0.0, 0.0)] * 5
    run = TrainConfig(**PAPER, disc_count=2, disc_turn=0.3, disc_tumble=0.2, disc_stop=0.4)
    assert (evaluate.Scene.of(run).discs.turn, evaluate.Scene.of(run).discs.tumble) == (0.3, 0.2)
    assert evaluate.Scene.of(run).discs.stop == 0.4 and evaluate.Scene.of(run, stop=0.0).discs.stop == 0.0
    empty = evaluate.Scene.of(run, count=0)
    assert (empty.discs.turn, empty.discs.tumble, empty.discs.stop) == (0.0, 0.0, 0.0)
    mixed = TrainConfig(**PAPER, disc_count=24, disc_min_count=4)
    assert evaluate.Scene.of(mixed).discs.min_count == -1  # evaluation: every disc in every episode
    assert list(ex.chosen_variants("wandering", "")) == [ex.DENSE, ex.WANDER]
    assert list(ex.chosen_variants("tumbling", "")) == [ex.DENSE, ex.WANDER, ex.TUMBLE]
    assert list(ex.chosen_variants("stopping", "")) == [ex.DENSE, ex.WANDER, ex.TUMBLE, ex.STOP]
    assert ex.STUDIES["tumbling"][ex.TUMBLE]["disc_tumble"] == ex.TUMBLE_RATE
    assert ex.STUDIES["stopping"][ex.STOP]["disc_stop"] == ex.STOP_RATE
    for study in ("wandering", "tumbling", "stopping"):
        assert ex.STUDIES[study][ex.DENSE] == ex.STUDIES["obstacles"][ex.DENSE]  # the same runs, --reuse
        assert ex.scenes(study) == [8, 24] and ex.picture_tag(study, "dense") == f"dense-{study}"
        foresee = ex.chosen_baselines(study, "local-foresee")[0]
        assert foresee.horizon == ex.REPLAN_HORIZON[study] and str(foresee.horizon) in foresee.label
    assert wander_run["disc_turn"] == ex.STUDY_MOTION["wandering"]["turn"] > 0
    assert ex.STUDY_MOTION["tumbling"]["tumble"] == ex.TUMBLE_RATE > 0
    assert ex.STUDY_MOTION["stopping"]["stop"] == ex.STOP_RATE > 0
    assert "obstacles" not in ex.STUDY_MOTION and ex.picture_tag("obstacles", "dense") == "dense"


def test_the_path_strip_leaves_settings_not_evaluated_blank(tmp_path):
    from PIL import Image

    from jaxnav.studies import experiments as ex
    for name, width, colour in (("a8", 30, "red"), ("a48", 20, "blue"), ("b8", 30, "green")):
        Image.new("RGB", (width, 10), colour).save(tmp_path / f"{name}.png")
    f = lambda n: str(tmp_path / f"{n}.png")
    strip = ex.path_strip([[f("a8"), f("a48")], [f("b8"), f("b48")], [f("c8"), f("c48")]])  # c: no pictures
    assert strip.size == (30 + 8 + 20, 20)  # two rows; the columns as wide as their pictures, 8 apart
    assert strip.getpixel((45, 5)) == (0, 0, 255) and strip.getpixel((45, 15)) == (255, 255, 255)  # b48 blank
    assert strip.getpixel((5, 15)) == (0, 128, 0)


def test_a_study_run_for_some_variants_keeps_every_other_row(tmp_path, capsys):
    """`--variants mixed` redoes the mixed-density variant alone and keeps the other variant and every
    baseline from the study's JSON; `--baselines-only` keeps the variants and redoes the baselines; rows
    come variants first, in the study's order. Wrong uses are one-line errors before anything is written."""
    from jaxnav.studies import experiments as ex
    saved = {ex.MIXED: {"a": "old mixed"}, ex.follow_name("geodesic"): {"a": "f"}, ex.MOVING: {"a": "m"},
             ex.REPLAN: {"a": "r"}}
    assert list(ex.chosen_variants("obstacles", "mixed")) == [ex.MIXED]
    assert list(ex.chosen_variants("obstacles", "")) == [ex.MOVING, ex.DENSE, ex.MIXED, ex.DENSER]
    with pytest.raises(ValueError, match="variants are moving, dense, mixed, dense48"):
        ex.chosen_variants("obstacles", "mixed,nope")
    assert ex.redone_rows(saved, "obstacles", [ex.MIXED]) == [ex.MIXED]
    assert ex.redone_rows(saved, "obstacles", None) == [ex.follow_name("geodesic"), ex.REPLAN]  # the baselines
    assert [b.tag for b in ex.chosen_baselines("obstacles", "")] == ["follow-geodesic", "replan", "local", "local-foresee",
                                                                   "mppi"]
    foresee = ex.chosen_baselines("obstacles", "local-foresee")
    h = ex.REPLAN_HORIZON["obstacles"]
    assert [(b.label, b.window, b.horizon) for b in foresee] == [(ex.foresee_name(h), ex.REPLAN_WINDOW, h)]
    # --baselines-only --baselines local-foresee
    assert ex.redone_rows(saved, "obstacles", None, foresee) == [ex.foresee_name(h)]
    assert [b.tag for b in ex.chosen_baselines("guidance", "")] == ["follow-euclidean", "follow-geodesic", "replan",
                                                                    "mppi"]
    kept = ex.kept_cells(saved, ex.redone_rows(saved, "obstacles", [ex.MIXED]), ["a"])
    assert kept == {ex.follow_name("geodesic"): {"a": "f"}, ex.MOVING: {"a": "m"}, ex.REPLAN: {"a": "r"}}
    order = list(ex.ordered({**kept, ex.MIXED: {"a": "new"}}, "obstacles"))
    assert order == [ex.MOVING, ex.MIXED, ex.follow_name("geodesic"), ex.REPLAN]
    docs = tmp_path / "docs"
    for argv, needle in ((["--variants", "nope"], "variants are moving, dense, mixed"),
                         (["--variants", "mixed", "--baselines-only"], "choose one"),
                         (["--variants", "mixed"], "does not exist"),
                         (["--densities", "48", "--reuse"], "--densities adds to"),
                         (["--densities", "48"], "does not train: add --reuse"),
                         (["--baselines", "local"], "add --baselines-only"),
                         (["--baselines-only", "--baselines", "local,nope"], "baselines are follow-geodesic, replan, local"),
                         (["--densities", "12"], "evaluates at 8, 24, 48 obstacles, got '12'"),
                         (["--densities", "8,x"], "got '8,x'"),
                         (["--study", "guidance", "--densities", "8"], "guidance study evaluates at no obstacle counts")):
        with pytest.raises(SystemExit) as e:
            ex.main(["--study", "obstacles", "--docs", str(docs), "--out", str(tmp_path / "runs"), *argv])  # last wins
        assert e.value.code == 2 and needle in capsys.readouterr().err.strip().splitlines()[-1]
    assert not docs.exists() and not (tmp_path / "runs").exists()
