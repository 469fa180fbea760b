"""eval.py's MPPI controller and safety shield end to end: the table, and the JSON's rows and rates."""
import json

import pytest
from helpers import inproc


@pytest.mark.slow
def test_eval_runs_mppi_under_the_shield_among_discs(tmp_path):
    out = tmp_path / "ev"
    proc = inproc("eval.py", "--controller", "mppi", "--shield", "--map", "room16.png", "--episodes", "6",
                  "--disc-count", "2", "--mppi-samples", "32", "--mppi-horizon", "8", "--max-steps", "80",
                  "--out", str(out), cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "controller mppi + shield" in proc.stdout and "shield" in proc.stdout.splitlines()[1]
    res = json.loads((out / "room16-mppi-shield.json").read_text())
    assert res["controller"] == "mppi + shield"
    row = res["per_seed"][0]
    assert 0.0 <= row["shield"]["mean"] <= 1.0 and row["success"]["n"] == 6
