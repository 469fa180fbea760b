"""ONNX export: the file's actions under onnxruntime equal JAX's on recorded observations, for the point
agent and a diff-drive robot with lidar; the shield's file equals the JAX shield; and the robot's Policy
builds the environment's observation."""
import contextlib
import io

import jax
import numpy as np
import pytest
from test_policy import saved

from jaxnav.adapters import onnx_export, policy
from jaxnav.cli import export as export_cli
from jaxnav.control import shield
from jaxnav.env import nav
from jaxnav.maps.files import read_blocked, resolve_map_path
from jaxnav.train import checkpoint

ROBOT = dict(robot_drive="diff", robot_sensor="lidar", robot_radius=0.5, disc_count=2)


def export(*args):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = export_cli.main(list(args))
        except SystemExit as e:  # the parser's own errors
            code = e.code
    return code, out.getvalue(), err.getvalue()


@pytest.mark.slow
@pytest.mark.parametrize("robot", [{}, ROBOT], ids=["point", "diff-lidar"])
def test_onnx_actions_equal_jax_on_recorded_observations(tmp_path, robot):
    path = saved(tmp_path, **robot)
    out = str(tmp_path / "policy.onnx")
    code, stdout, stderr = export(path, out, "--check", "1000")
    assert code == 0, stderr
    assert "checked on 1,000 recorded observations" in stdout and stderr == ""
    pi = policy.load(path)
    sensor, goal = onnx_export.recorded(pi, *checkpoint.load(path).bank[0][::-1], 1000, seed=7)
    assert len(goal) == 1000 and np.ptp(goal[:, 0]) > 0.1  # observations that differ
    np.testing.assert_allclose(onnx_export.run(out, sensor, goal), pi(sensor, goal), atol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("escapes", [False, True])  # True: with retreats as well
def test_the_shield_file_equals_the_jax_shield(tmp_path, escapes):
    path = saved(tmp_path, robot_drive="diff", robot_radius=0.5, disc_count=2)
    out, guard = str(tmp_path / "policy.onnx"), str(tmp_path / "shield.onnx")
    code, stdout, stderr = export(path, out, "--shield", guard, "--shield-map", "maze2.png", "--check", "200",
                                  *(["--shield-escapes", "--shield-retreats"] if escapes else []))
    assert code == 0, stderr
    assert "shield checked on 200 states" in stdout and "wrote " + guard in stdout and stderr == ""
    blocked = read_blocked(resolve_map_path("maze2.png"))
    pi = policy.load(path)
    sp = pi.shield_params(blocked, 2, shield.ShieldSpec(escapes=escapes, retreats=escapes))
    cases = onnx_export.shield_cases(sp, blocked, 2, 300, seed=11)  # other states than the CLI's check
    worst, changed = onnx_export.check_shield(sp, 2, guard, cases)
    assert worst <= 1e-5 and 30 < changed < 270  # it both passes and replaces actions


def test_export_refuses_bad_input_with_one_line(tmp_path):
    path = saved(tmp_path)
    (tmp_path / "d.onnx").mkdir()
    for args, needle in [([path, str(tmp_path / "p.txt")], ".onnx"), ([path, "no/such/dir/p.onnx"], "no folder"),
                         ([str(tmp_path / "none"), str(tmp_path / "p.onnx")], "none"),
                         ([path, str(tmp_path / "p.onnx"), "--check", "-1"], "--check"),
                         ([path, str(tmp_path / "d.onnx")], "is a folder"),
                         ([path, "/proc/p.onnx"], "cannot write in /proc"),
                         ([path, "x.onnx", "--sed", "1"], "did you mean --seed?"),
                         ([path, str(tmp_path / "p.onnx"), "--shield-horizon", "5"], "--shield-horizon: only with --shield"),
                         ([path, str(tmp_path / "p.onnx"), "--shield-map", "maze2.png"], "--shield-map: only with"),
                         ([path, str(tmp_path / "p.onnx"), "--shield-escapes"], "--shield-escapes: only with"),
                         ([path, str(tmp_path / "p.onnx"), "--shield-retreats"], "--shield-retreats: only with"),
                         ([path, str(tmp_path / "p.onnx"), "--shield", str(tmp_path / "s.txt")], "s.txt: the output file"),
                         ([path, str(tmp_path / "p.onnx"), "--shield", str(tmp_path / "s.onnx"), "--shield-horizon", "0"],
                          "--shield-horizon must be in [1, 64]")]:
        code, _, stderr = export(*args)
        assert code == 2 and stderr.count("\n") == 1 and stderr.startswith("error:") and needle in stderr
    assert [p.name for p in tmp_path.glob("*.onnx")] == ["d.onnx"] and not list(tmp_path.glob(".tmp-*"))


@pytest.mark.slow
def test_robot_policy_act_builds_the_environment_observation(tmp_path):
    path = saved(tmp_path, **ROBOT)
    pi = policy.load(path)
    loaded = checkpoint.load(path)
    from jaxnav.train import bank
    params = bank.env_params_for(bank.bank_for(loaded.config), loaded.config)
    state = nav.fresh_states(jax.random.PRNGKey(3), params, 6)
    state = nav.vector_step_env(state, nav.random_actions(jax.random.PRNGKey(4), 6), params,
                                jax.random.split(jax.random.PRNGKey(5), 6))[0]  # moving: velocities, discs' past
    obs = jax.vmap(nav.observe, (0, None))(state, params)
    want = pi(np.asarray(obs.patch), np.asarray(obs.goal))
    got = pi.act(loaded.blocked, np.asarray(state.pos), np.asarray(state.goal), np.asarray(state.obstacles.pos),
                 np.asarray(state.obstacles.prev), heading=np.asarray(state.drive.heading),
                 velocity=np.stack([np.asarray(state.drive.speed), np.asarray(state.drive.turn)], 1))
    np.testing.assert_allclose(got, want, atol=1e-5)
    with pytest.raises(ValueError, match="heading="):
        pi.act(loaded.blocked, np.asarray(state.pos), np.asarray(state.goal), np.asarray(state.obstacles.pos))
