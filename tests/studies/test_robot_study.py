"""The robot study's table and its --json merge, without evaluating anything."""
import json

from jaxnav.studies import robot


def _row(success, collision):
    return {"success": success, "collision": collision}


def test_table_shows_a_run_added_at_one_disc_count_and_leaves_the_others_blank():
    out = {"results": {"scatter-10.png": {"8": {"follow": _row(0.5, 0.4), "new": _row(0.8, 0.1)},
                                          "24": {"follow": _row(0.25, 0.7)}}}}
    lines = robot.table(out).splitlines()
    assert lines[0] == "| map | discs | follow | new |"
    assert lines[2] == "| scatter-10.png | 8 | 50.0% / 40.0% | 80.0% / 10.0% |"
    assert lines[3] == "| scatter-10.png | 24 | 25.0% / 70.0% | — |"


def test_policy_only_at_one_disc_count_merges_into_the_json(tmp_path, monkeypatch, capsys):
    path = tmp_path / "robot.json"
    old = {"run": "r", "episodes": 1, "min_clearance": 1.2, "skipped": {},
           "results": {"a.png": {"8": {"follow": _row(0.5, 0.4)}, "24": {"follow": _row(0.25, 0.7)}}}}
    path.write_text(json.dumps(old))
    new = {"run": "s", "episodes": 1, "min_clearance": 1.2, "skipped": {},
           "results": {"a.png": {"8": {"mine": _row(0.9, 0.05)}}}}
    monkeypatch.setattr(robot, "study", lambda *a, **k: new)
    assert robot.main(["s", "--discs", "8", "--policy-only", "mine", "--json", str(path)]) == 0
    saved = json.loads(path.read_text())
    assert saved["results"]["a.png"]["8"] == {"follow": _row(0.5, 0.4), "mine": _row(0.9, 0.05)}
    assert saved["results"]["a.png"]["24"] == {"follow": _row(0.25, 0.7)}
    assert saved["runs"] == {"mine": "s"}
    assert "| a.png | 24 | 25.0% / 70.0% | — |" in capsys.readouterr().out


def test_an_unwritable_json_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(robot, "study", lambda *a, **k: {"results": {}, "skipped": {}})
    bad = tmp_path / "no-such-folder" / "robot.json"
    assert robot.main(["s", "--json", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --json:") and str(bad) in err[0]


def test_a_rows_label_names_its_shield_and_an_unknown_option_is_refused(capsys):
    assert robot.guard_of("learned") is None and robot.guard_of("learned + shieldy") is None
    plain, both = robot.guard_of("learned + shield"), robot.guard_of("learned + shield, prioritized, escapes")
    assert (plain.escapes, plain.prioritized) == (False, False) and (both.escapes, both.prioritized) == (True, True)
    assert robot.guard_of("learned + shield, escapes").escapes
    out = robot.guard_of("learned + shield, horizon 8, margin 0.1, escapes, retreats")
    assert (out.horizon, out.escapes, out.retreats, plain.retreats) == (8, True, True, False)
    assert robot.guard_of("learned + shield, recover 25").recover == 25 and plain.recover == 0
    assert robot.main(["no-such-run", "--policy-only", "learned + shield, sideways"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the shield's options are" in err[0] and "sideways" in err[0]


def test_a_label_sets_the_shields_horizon_and_margin():
    spec = robot.guard_of("learned + shield, horizon 6, margin 0.1")
    assert (spec.horizon, spec.margin, spec.escapes) == (6, 0.1, False)
    for bad in ("learned + shield, horizon", "learned + shield, escapes 0", "learned + shield, horizon 99"):
        try:
            robot.guard_of(bad)
        except ValueError:
            continue
        raise AssertionError(f"{bad!r} was accepted")


def test_bank_evaluates_the_runs_own_training_maps(monkeypatch):
    import numpy as np

    from jaxnav.config import TrainConfig
    maps = [("procedural-0-scattered", np.zeros((8, 8), bool)), ("procedural-1-rooms", np.ones((8, 8), bool))]
    loaded = type("L", (), {"config": TrainConfig(robot_radius=0.5), "bank": maps})()
    monkeypatch.setattr(robot.checkpoint, "load", lambda run: loaded)
    seen = []

    def on_map(loaded, path, *a, blocked=None, guard=None, **k):
        seen.append((path, blocked, guard.horizon if guard else None))
        met = {m: {"mean": 0.5} for m in ("success", "collision", "timeout", "stalled", "shield")}
        return type("E", (), {"per_seed": [met], "decision_ms": 1.0})()
    monkeypatch.setattr(robot.evaluate, "on_map", on_map)
    out = robot.study("r", 10, (24,), None, controllers=[("policy", 0, "learned + shield, horizon 6")], bank=1)
    assert [(p, b is maps[0][1], h) for p, b, h in seen] == [("bank-0 (procedural-0-scattered)", True, 6)]
    assert list(out["results"]) == ["bank-0 (procedural-0-scattered)"]
    assert robot.main(["r", "--bank", "-1"]) == 2


def test_only_picks_labels_that_hold_a_comma():
    assert robot.named("follow the guidance,replan, foreseeing 16 steps", "replan, foreseeing 16 steps")
    assert robot.named("follow the guidance,replan, foreseeing 16 steps", "follow the guidance")
    assert not robot.named("replan, foreseeing 16 steps", "replan every step")
    assert not robot.named("MPPI", "learned")


def test_a_map_the_scene_cannot_use_is_skipped_and_any_other_error_ends_the_study(monkeypatch, capsys):
    import types

    from jaxnav.config import TrainConfig
    from jaxnav.maps.errors import MapError
    fake = types.SimpleNamespace(config=TrainConfig(robot_radius=0.5, min_clearance=1.2), bank=[])
    monkeypatch.setattr(robot.checkpoint, "load", lambda run: fake)

    def unusable(*a, **k):
        raise MapError("map m: no room")

    monkeypatch.setattr(robot.evaluate, "on_map", unusable)
    out = robot.study("r", 1, (8,), None, controllers=[("policy", 0, "learned")])
    assert out["results"] == {} and set(out["skipped"]) == set(robot.FAMILIES)

    def broken(*a, **k):
        raise ValueError("a bug's message")

    monkeypatch.setattr(robot.evaluate, "on_map", broken)
    assert robot.main(["r", "--discs", "8", "--policy-only", "learned"]) == 2
    assert "a bug's message" in capsys.readouterr().err  # one error, not every map skipped
