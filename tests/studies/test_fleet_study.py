"""The fleet study's --seed and --json handling, without evaluating anything."""
import json

from jaxnav.studies import fleet as study


def _fake(monkeypatch, calls):
    monkeypatch.setattr(study.checkpoint, "load", lambda run: object())

    def held_out(loaded, agents, fleets, min_clearance, seed, controllers=study.CONTROLLERS):
        calls.append(seed)
        return {"a.png": {label: {"success": 0.5 + seed / 10} for _, label in controllers}}, {}
    monkeypatch.setattr(study, "held_out", held_out)
    monkeypatch.setattr(study, "table", lambda rows, keys: "")


def test_another_draw_goes_to_its_own_json_with_its_seed(tmp_path, monkeypatch):
    calls = []
    _fake(monkeypatch, calls)
    path = tmp_path / "seed1.json"
    assert study.main(["r", "--seed", "1", "--parts", "held_out", "--only", "learned", "--json", str(path)]) == 0
    assert calls == [1]
    saved = json.loads(path.read_text())
    assert saved["held_out_settings"]["seed"] == 1
    assert saved["held_out"] == {"a.png": {"learned": {"success": 0.6}}}
    assert study.main(["r", "--seed", "1", "--parts", "held_out", "--policy-only", "mine", "--json", str(path)]) == 0
    assert set(json.loads(path.read_text())["held_out"]["a.png"]) == {"learned", "mine"}


def test_seed_0_writes_the_settings_as_before(tmp_path, monkeypatch):
    _fake(monkeypatch, [])
    path = tmp_path / "fleet.json"
    assert study.main(["r", "--parts", "held_out", "--json", str(path)]) == 0
    assert json.loads(path.read_text())["held_out_settings"] == {"fleets": 25, "agents": 8, "min_clearance": 1.5}


def test_a_seed_other_than_the_jsons_draw_is_refused_and_the_json_kept(tmp_path, monkeypatch, capsys):
    calls = []
    _fake(monkeypatch, calls)
    path = tmp_path / "fleet.json"
    path.write_text(json.dumps({"run": "r", "held_out": {"a.png": {"learned": {"success": 0.5}}},
                                "held_out_settings": {"fleets": 25, "agents": 8, "min_clearance": 1.5}}))
    before = path.read_text()
    assert study.main(["r", "--seed", "2", "--parts", "held_out", "--only", "learned", "--json", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seed 2" in err[0] and "seed 0" in err[0]
    assert calls == [] and path.read_text() == before


def test_an_unwritable_json_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    _fake(monkeypatch, [])
    bad = tmp_path / "no-such-folder" / "fleet.json"
    assert study.main(["r", "--parts", "held_out", "--json", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --json:") and str(bad) in err[0]
