"""train.py and eval.py as a user runs them: subprocesses, bad input, checkpoints, resume, determinism."""
import glob
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import CACHE, ROOT, TINY, assert_clean_error, cli, cli_env, inproc
from PIL import Image


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "a")
    proc = cli("train.py", *TINY, "--out", out, "--tensorboard", os.path.join(out, "tb"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


@pytest.mark.slow
def test_train_writes_a_complete_run(tiny_run):
    out, proc = tiny_run
    for name in ("checkpoint.ckpt", "metrics.csv", "timing.csv", "curves.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    rows = open(os.path.join(out, "metrics.csv")).read().splitlines()
    assert rows[0].startswith("seed,chunk,env_steps,greedy_success") and len(rows) == 1 + 30
    assert proc.stdout.startswith("done: 4,800 env steps")
    assert "replay buffer: 512 transitions" in proc.stderr and "steps/s" in proc.stderr
    assert f"(compilation cache: {CACHE})" in proc.stderr  # train.py's own, from JAXNAV_CACHE_DIR (helpers.cli_env)
    assert Image.open(os.path.join(out, "curves.png")).size[0] > 100
    lines = proc.stderr.splitlines()
    assert "compiling the training program" in proc.stderr and " left" in lines[-2] and lines[-1].endswith("  done")
    events = b"".join(open(p, "rb").read() for p in glob.glob(os.path.join(out, "tb", "events.out.tfevents.*")))
    assert all(f"seed0/{c}".encode() in events for c in ("greedy_success", "critic_loss", "ep_return"))


@pytest.mark.slow
def test_sigkill_then_resume_equals_uninterrupted(tiny_run, tmp_path):
    """A run killed after two chunks and resumed writes the same metrics.csv bytes as the uninterrupted
    run of the same seed (so two runs of one seed and config agree byte for byte, killed or not)."""
    out, _ = tiny_run
    run = str(tmp_path / "killed")
    env = cli_env()
    p = subprocess.Popen([sys.executable, os.path.join(ROOT, "train.py"), *TINY, "--out", run],
                         cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = os.path.join(run, "metrics.csv")
    deadline = time.time() + 180
    while time.time() < deadline and p.poll() is None:
        if os.path.exists(metrics) and len(open(metrics).read().splitlines()) >= 3:  # two chunks saved
            break
        time.sleep(0.005)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert p.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    done = len(open(metrics).read().splitlines()) - 1
    assert 2 <= done < 30
    proc = inproc("train.py", "--resume", run)  # the same program (the session's compilation cache), no new interpreter
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert open(os.path.join(out, "metrics.csv"), "rb").read() == open(metrics, "rb").read()


@pytest.mark.slow
def test_evaluating_every_few_chunks_trains_the_same_and_ends_with_the_same_figure(tiny_run, tmp_path):
    """--eval-every 7 evaluates after chunks 7, 14, 21, 28 and the last (30): those rows equal the default
    run's, the others have no greedy figure, and every training column of every row is the same."""
    import csv
    out, _ = tiny_run
    run = str(tmp_path / "sparse")
    proc = inproc("train.py", *TINY, "--eval-every", "7", "--out", run)
    assert proc.returncode == 0, proc.stderr[-3000:]
    every, sparse = (list(csv.DictReader(open(os.path.join(d, "metrics.csv")))) for d in (out, run))
    assert len(every) == len(sparse) == 30
    for a, b in zip(every, sparse):
        evaluated = int(a["chunk"]) + 1 in (7, 14, 21, 28, 30)
        assert {k: v for k, v in a.items() if not k.startswith("greedy")} == \
               {k: v for k, v in b.items() if not k.startswith("greedy")}
        assert (b["greedy_success"] == a["greedy_success"]) if evaluated else b["greedy_success"] == "nan"
    assert proc.stdout.split(";")[1] == tiny_run[1].stdout.split(";")[1]  # the final greedy figure


@pytest.mark.slow
def test_refuses_existing_run_folder(tiny_run):
    out, _ = tiny_run
    assert_clean_error(inproc("train.py", *TINY, "--out", out), "--resume", "--overwrite")


@pytest.mark.slow
def test_eval_end_to_end(tiny_run, tmp_path):
    out, _ = tiny_run
    proc = inproc("eval.py", "--checkpoint", out, "--episodes", "30", "--max-steps", "40", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.load(open(tmp_path / "room16.json"))
    assert res["episodes"] == 30 and len(res["per_seed"]) == 1
    s = res["per_seed"][0]
    assert s["success"]["mean"] + s["timeout"]["mean"] == pytest.approx(1.0)
    assert Image.open(tmp_path / "room16.png").size[0] > 50
    assert "success" in proc.stdout and "length_ratio" in proc.stdout


@pytest.mark.slow
def test_eval_scenario_files(tiny_run, tmp_path):
    out, _ = tiny_run
    scen = tmp_path / "r.scen"
    scen.write_text("version 1\n0\troom16.map\t16\t16\t3\t3\t12\t12\t12.7\n0\troom16.map\t16\t16\t12\t3\t3\t12\t12.7\n")
    proc = inproc("eval.py", "--checkpoint", out, "--scenarios", str(scen), "--max-steps", "40", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.load(open(tmp_path / "room16.json"))["episodes"] == 2
    bad = tmp_path / "bad.scen"
    bad.write_text("version 1\n0\tx.map\t20\t20\t3\t3\t12\t12\t12.7\n")
    assert_clean_error(inproc("eval.py", "--checkpoint", out, "--scenarios", str(bad)), "20x20", "16x16")


@pytest.mark.slow
def test_baseline_needs_no_checkpoint_and_bad_eval_flags(tmp_path):
    """Without any run, eval.py evaluates a baseline on a named map (and the policy asks for a checkpoint)."""
    proc = inproc("eval.py", "--controller", "follow", "--map", "room16.png", "--disc-count", "2", "--episodes", "6",
               "--max-steps", "30", "--out", str(tmp_path / "ev"), cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.load(open(tmp_path / "ev" / "room16-follow.json"))
    assert res["checkpoint"] is None and res["disc_count"] == 2 and res["guidance"] == "geodesic"  # the default config's
    assert_clean_error(inproc("eval.py", "--map", "room16.png", cwd=str(tmp_path)), "no checkpoint under runs/")
    assert_clean_error(inproc("eval.py", "--controller", "follow", cwd=str(tmp_path)), "--map")
    taken = tmp_path / "taken"  # a file where --out names a folder
    taken.write_text("kept")
    for flags, needle in ((["--disc-count", "-1"], "--disc-count"), (["--gif", "x.png"], "--gif"),
                          (["--gif", str(tmp_path / "no" / "x.gif")], "folder"), (["--replan-window", "-2"], "window"),
                          (["--replan-horizon", "99"], "--replan-horizon must be in [0, 64]"),
                          (["--disc-radius", "40", "--disc-count", "1"], "--disc-radius"),
                          (["--disc-turn", "4", "--disc-count", "1"], "--disc-turn must be in [0, pi]"),
                          (["--disc-turn", "0.5"], "--disc-turn changes the moving obstacles' courses"),
                          (["--disc-tumble", "1.5", "--disc-count", "1"], "--disc-tumble must be a probability"),
                          (["--disc-tumble", "0.1"], "--disc-tumble changes the moving obstacles' courses"),
                          (["--disc-stop", "-0.5", "--disc-count", "1"], "--disc-stop must be a probability"),
                          (["--disc-stop", "0.1"], "--disc-stop changes the moving obstacles' courses"),
                          (["--out", str(taken)], "exists and is not a folder")):
        assert_clean_error(inproc("eval.py", "--controller", "replan", "--map", "room16.png", *flags, cwd=str(tmp_path)),
                           needle)
    assert not os.path.exists(tmp_path / "x.png") and taken.read_text() == "kept"


def write_bad_map(tmp_path, case):
    p = tmp_path / f"{case}.png"
    if case == "missing":
        return str(p)
    if case == "directory":
        os.mkdir(p)
    elif case == "empty":
        p.write_bytes(b"")
    elif case == "text":
        p.write_text("not an image\n" * 20)
    elif case == "truncated":
        Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64), dtype=np.uint8)).save(p)
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])
    elif case == "1x1":
        Image.new("L", (1, 1), 255).save(p)
    elif case == "small":
        Image.new("L", (10, 30), 255).save(p)
    elif case == "black":
        Image.new("L", (20, 20), 0).save(p)
    elif case == "narrow":
        a = np.zeros((20, 20), np.uint8)
        a[8:12] = 255
        Image.fromarray(a).save(p)
    elif case == "fragmented":
        a = np.zeros((30, 30), np.uint8)
        for i in range(3):
            for j in range(3):
                a[1 + 10 * i: 8 + 10 * i, 1 + 10 * j: 8 + 10 * j] = 255
        Image.fromarray(a).save(p)
    return str(p)


BAD_MAPS = {"missing": "not found", "directory": "directory", "empty": "empty", "text": "not an image",
            "truncated": "truncated", "1x1": "smaller than", "small": "smaller than", "black": "no free cell",
            "narrow": "clearance", "fragmented": "no valid start/goal pair"}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(BAD_MAPS))
def test_bad_maps(tmp_path, case):
    path = write_bad_map(tmp_path, case)
    out = tmp_path / "out"
    run = cli if case == "missing" else inproc  # one case as a real process, the others in this one
    proc = run("train.py", "--map", path, "--out", str(out))
    assert_clean_error(proc, path, BAD_MAPS[case])
    assert not out.exists(), "a bad map must not leave an output folder behind"


@pytest.mark.parametrize("flags,needle", [
    (["--num-envs", "0"], "--num-envs"), (["--num-envs", "-4"], "--num-envs"), (["--total-steps", "0"], "--total-steps"),
    (["--batch-size", "2.5"], "--batch-size"), (["--gamma", "1.5"], "--gamma"), (["--conv", "3x3"], "--conv"),
    (["--policy", "best"], "--policy"),
    (["--guidance", "straight"], "--guidance"), (["--map", "no-such-*.png"], "matches no file"),
    (["--procedural", "-2"], "--procedural"), (["--disc-count", "-1"], "--disc-count"),
    (["--disc-speed", "9"], "--disc-speed"), (["--disc-count", "8", "--disc-min-count", "9"], "--disc-min-count"),
    (["--disc-min-count", "-2"], "--disc-min-count"), (["--disc-count", "2", "--disc-turn", "-0.1"], "--disc-turn"),
    (["--disc-turn", "0.5"], "add --disc-count"),
    (["--disc-count", "2", "--disc-tumble", "-0.1"], "--disc-tumble"),
    (["--disc-tumble", "0.1"], "add --disc-count"), (["--disc-count", "2", "--disc-stop", "1.5"], "--disc-stop"),
    (["--disc-stop", "0.1"], "add --disc-count"),
    (["--map", "room16.png", "--disc-count", "1", "--disc-radius", "6"], "no room for a moving obstacle"),
])
def test_bad_flags(tmp_path, flags, needle):
    proc = inproc("train.py", *flags, "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert needle in proc.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "o").exists()


def test_unknown_flag_and_unwritable_out(tmp_path):
    proc = inproc("train.py", "--num-envz", "4")
    assert_clean_error(proc, "--num-envz: no such flag; did you mean --num-envs?")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_clean_error(inproc("train.py", *TINY, "--out", str(blocker / "sub")), "--out", "cannot write")
    assert_clean_error(inproc("train.py", *TINY, "--out", str(blocker)), "--out", "exists and is not a folder")
    assert blocker.read_text() == "x"


def test_progress_line_shows_a_dash_where_no_training_episode_ended():
    from jaxnav.train.records import progress_line
    row = {"greedy_success": 0.5, "success_rate": 0.25, "ep_return": -3.5}
    line = progress_line(100, 1000, 5000.0, row)
    assert "greedy  50.0%  train  25.0%  return    -3.50" in line
    blank = progress_line(100, 1000, 5000.0, {**row, "success_rate": float("nan"), "ep_return": float("nan")})
    assert "nan" not in blank and blank.endswith("train      -  return        -") and len(blank) == len(line)
    assert progress_line(100, 1000, 5000.0, row, 200.4).endswith("return    -3.50  3 min 20 s left")
    assert progress_line(1000, 1000, 5000.0, row, 0.0).endswith("  done")


def test_memory_estimate_refuses_huge_runs(tmp_path):
    proc = inproc("train.py", "--paper", "--buffer-size", str(10**12), "--out", str(tmp_path / "o"))
    assert_clean_error(proc, "GiB", "--buffer-size")
    proc = inproc("train.py", "--paper", "--num-envs", str(10**9), "--out", str(tmp_path / "o"))
    assert_clean_error(proc, "GiB", "--num-envs 1,000,000,000")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_bad_checkpoints(tiny_run, tmp_path):
    out, _ = tiny_run
    good = open(os.path.join(out, "checkpoint.ckpt"), "rb").read()
    assert_clean_error(inproc("eval.py", "--checkpoint", str(tmp_path / "none.ckpt")), "not found")
    (tmp_path / "trunc.ckpt").write_bytes(good[: len(good) // 2])
    assert_clean_error(inproc("eval.py", "--checkpoint", str(tmp_path / "trunc.ckpt")), "truncated")
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF
    (tmp_path / "flip.ckpt").write_bytes(bytes(flipped))
    assert_clean_error(inproc("eval.py", "--checkpoint", str(tmp_path / "flip.ckpt")), "corrupted")
    (tmp_path / "junk.ckpt").write_bytes(b"hello")
    assert_clean_error(inproc("eval.py", "--checkpoint", str(tmp_path / "junk.ckpt")), "not a jaxnav checkpoint")
    assert_clean_error(inproc("train.py", "--resume", str(tmp_path / "trunc.ckpt")), "truncated")


@pytest.mark.slow
def test_policy_choice_and_checkpoints_from_before_it(tiny_run, tmp_path, monkeypatch):
    """eval.py evaluates the actor --policy names (default: the target actor); a checkpoint written
    without the field evaluates the online actor, as runs from before it did."""
    import dataclasses

    import jax

    from jaxnav.evaluation import evaluate
    from jaxnav.learn import ddpg
    from jaxnav.train import checkpoint
    out, _ = tiny_run
    ld = checkpoint.load(out)
    nets = ddpg.make_networks(ld.config.learner)
    learner = ld.state["learner"]
    leaves = lambda t: jax.tree_util.tree_leaves(t)
    assert ld.config.policy == "target"
    assert not all(np.array_equal(a, b) for a, b in zip(leaves(learner["actor"]), leaves(learner["actor_target"])))
    for policy, field in (("target", "actor_target"), ("online", "actor")):
        got = evaluate.checked_actor(dataclasses.replace(ld, config=dataclasses.replace(ld.config, policy=policy)), nets, 11)
        assert all(np.array_equal(a, b) for a, b in zip(leaves(got), leaves(learner[field])))
    real_asdict = dataclasses.asdict
    monkeypatch.setattr(checkpoint.dataclasses, "asdict",
                        lambda c: {k: v for k, v in real_asdict(c).items() if k != "policy"})
    checkpoint.save(str(tmp_path / "old.ckpt"), ld.config, ld.bank, ld.state, ld.extra)
    monkeypatch.undo()
    assert checkpoint.load(str(tmp_path / "old.ckpt")).config.policy == "online"


@pytest.mark.slow
def test_incompatible_checkpoint(tiny_run, tmp_path):
    """A checkpoint whose parameters do not fit its network (edited config) is refused, not crashed on."""
    import dataclasses

    from jaxnav.train import checkpoint
    out, _ = tiny_run
    ld = checkpoint.load(out)
    other = dataclasses.replace(ld.config, hidden="48")
    path = str(tmp_path / "other.ckpt")
    tree_state = ld.state
    checkpoint.save(path, other, ld.bank, tree_state, ld.extra)
    assert_clean_error(inproc("eval.py", "--checkpoint", path), "do not fit")
    os.makedirs(tmp_path / "run")
    os.replace(path, tmp_path / "run" / "checkpoint.ckpt")
    assert_clean_error(inproc("train.py", "--resume", str(tmp_path / "run")), "this configuration")


@pytest.mark.slow
def test_sigint_saves_and_says_how_to_resume(tmp_path):
    run = str(tmp_path / "int")
    env = cli_env()
    p = subprocess.Popen([sys.executable, os.path.join(ROOT, "train.py"), *TINY, "--total-steps", "480000", "--out", run],
                         cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = os.path.join(run, "metrics.csv")
    deadline = time.time() + 180
    while time.time() < deadline and not os.path.exists(metrics):
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err[-2000:]
    assert f"python train.py --resume {run}" in out and "Traceback" not in err
    rows = len(open(metrics).read().splitlines()) - 1
    assert 1 <= rows < 3000
    from jaxnav.train import checkpoint
    assert checkpoint.load(run).extra["chunks"] == rows  # the checkpoint holds exactly the rows written


@pytest.mark.slow
def test_nan_guard_keeps_last_good_checkpoint(tiny_run, tmp_path):
    """Resume a good run with an exploding critic learning rate: the run stops naming the quantity and
    the step, exit code 3, and the checkpoint on disk is the last good one, byte for byte. The progress
    lines reach the stderr of this call, though the training module was imported before it."""
    import dataclasses
    import shutil

    import jaxnav.train.loop  # noqa: F401  (imported before the run, as the docstring says)
    from jaxnav.train import checkpoint
    out, _ = tiny_run
    run = tmp_path / "nan"
    shutil.copytree(out, run)
    ld = checkpoint.load(str(run))
    bad = dataclasses.replace(ld.config, critic_lr=1e30, actor_lr=1e30, max_grad_norm=1e30, total_steps=9600)
    checkpoint.save(str(run / "checkpoint.ckpt"), bad, ld.bank, ld.state, ld.extra)
    before = (run / "checkpoint.ckpt").read_bytes()
    proc = inproc("train.py", "--resume", str(run))
    assert proc.returncode == 3, proc.stderr[-2000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: non-finite") and "env step" in last and "last good checkpoint" in last
    assert "replay buffer: 512 transitions" in proc.stderr
    assert (run / "checkpoint.ckpt").read_bytes() == before


@pytest.mark.parametrize("script", ["train.py", "eval.py"])
def test_help_states_each_default_once(script):
    proc = inproc(script, "--help")
    assert proc.returncode == 0 and "usage:" in proc.stdout
    text = " ".join(proc.stdout.split())  # argparse wraps help over lines
    for entry in text.split(" --")[1:]:
        assert entry.count("(default:") <= 1, entry


def test_a_warm_up_longer_than_the_run_is_named():
    from jaxnav.cli.train import warnings_for
    from jaxnav.config import TrainConfig
    short = TrainConfig(num_envs=16, total_steps=4800, warmup_steps=25_600)
    assert "--warmup-steps 25,600 covers the whole run of 4,800 env steps" in warnings_for(short)[0]
    assert warnings_for(TrainConfig()) == []  # the default run: 25,600 of 1,024,000 steps


def test_a_robot_at_the_point_agents_default_length_is_told_to_train_longer():
    from jaxnav.cli.train import warnings_for
    from jaxnav.config import TrainConfig
    for robot in ({"robot_drive": "diff"}, {"robot_radius": 0.5}, {"disc_count": 8}, {"agents": 4, "robot_radius": 0.5}):
        assert "pass --total-steps 2048000" in warnings_for(TrainConfig(**robot))[0]
        assert warnings_for(TrainConfig(total_steps=2_048_000, **robot)) == []


@pytest.mark.slow
def test_a_run_from_more_devices_resumes_on_those_here(tiny_run, tmp_path):
    """A checkpoint that names more devices than this process has resumes on these, saying so; asking for
    more devices than there are names the flag that makes host devices."""
    import dataclasses
    import shutil

    from jaxnav.train import checkpoint
    out, _ = tiny_run
    run = tmp_path / "many"
    shutil.copytree(out, run)
    ld = checkpoint.load(str(run))
    checkpoint.save(str(run / "checkpoint.ckpt"), dataclasses.replace(ld.config, devices=64), ld.bank, ld.state,
                    ld.extra)
    proc = inproc("train.py", "--resume", str(run), "--total-steps", "5120")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "resuming on the 1 device(s) here (the run had --devices 64)" in proc.stderr
    assert_clean_error(inproc("train.py", *TINY, "--devices", "64", "--out", str(tmp_path / "o")),
                       "--devices 64", "xla_force_host_platform_device_count")


@pytest.mark.slow
def test_eval_draws_pairs_on_a_map_of_narrow_corridors_with_min_clearance(tmp_path):
    """Corridors 3 cells wide leave no cell with the default clearance of 3: eval.py says so, and with
    --min-clearance it evaluates there."""
    grid = np.full((40, 40), 255, np.uint8)
    grid[4:37:4, 4:36] = 0  # a wall every 4 rows; the corridors between them meet at both ends
    grid[:, :2] = grid[:, -2:] = grid[:2] = grid[-2:] = 0
    path = str(tmp_path / "corridors.png")
    Image.fromarray(grid).save(path)
    common = ["--controller", "follow", "--map", path, "--episodes", "4", "--max-steps", "20", "--out", str(tmp_path / "ev")]
    assert_clean_error(inproc("eval.py", *common, cwd=str(tmp_path)), "clearance >= 3")
    proc = inproc("eval.py", *common, "--min-clearance", "1.0", "--min-goal-dist", "2", cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.load(open(tmp_path / "ev" / "corridors-follow.json"))["episodes"] == 4
    assert_clean_error(inproc("eval.py", *common, "--min-clearance", "-1", cwd=str(tmp_path)), "--min-clearance")
