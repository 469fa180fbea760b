"""The benchmark's --quick mode runs end to end, so the benchmark never rots."""
import json
import math

import pytest

from jaxnav.studies import bench

pytestmark = pytest.mark.slow  # trains, or runs the CLIs in processes of their own


def test_quick_benchmark(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert bench.main(["--quick", "--json", str(out)]) == 0
    res = json.load(open(out))
    rates = [r["steps_per_s"] for r in res["env"]] + [res["numpy_steps_per_s"], res["patch"]["slice"],
                                                      res["patch"]["map_coordinates"], res["matmul_peak_gflops"]]
    assert all(math.isfinite(r) and r > 0 for r in rates)
    assert res["patch"]["max_abs_difference"] < 1e-5
    for name in ("update", "update_xla_defaults"):  # the project's compiler options and XLA's defaults
        assert res[name]["flops"] > 0 and 0 < res[name]["fraction_of_peak"] < 1.5
    assert res["matmul_peak_gflops"] == max(res["matmul_gflops"].values())
    assert res["trainer"][0]["updates_per_s"] > 0
    geo = res["geodesic"]
    assert geo["ms_per_field"] > 0 and all(r > 0 for r in geo["env_steps_per_s"].values())
    assert res["memory"]["peak_rss_bytes"] > res["memory"]["buffer_bytes"] > 0
    assert [r["robot"] for r in res["robot"]["rows"]] == ["diff drive, body 0.5, 64-beam lidar, 8 discs"]
    assert 0 < res["robot"]["rows"][0]["fraction_of_static"] < 1.5
    moving = res["obstacles"][0]
    assert 0 < moving["steps_per_s"] and 0 < moving["fraction_of_static"] < 1.5
    ms = res["controllers"]["decision_ms"]
    assert set(ms) == {"policy", "follow", "replan", "replan_window_4"} and all(v > 0 for v in ms.values())
    assert "NumPy baseline" in capsys.readouterr().out
