"""A catalogue of bad input, each refused by the CLI with one `error:` line naming the flag or file, exit code
2, before anything is written. The fault kinds (killed runs, folders in use, failing writes, hosts that
never come) are tested in test_failures.py and test_cli.py; the map and yaml files in tests/maps/."""
import os

import numpy as np
import pytest
from helpers import TINY, assert_clean_error, inproc
from PIL import Image

TRAIN = [  # (flags, what the error line must name)
    (["--num-envs", "0"], "--num-envs"), (["--num-envs", str(1 << 31)], "--num-envs"),
    (["--total-steps", "0"], "--total-steps"), (["--total-steps", "-5"], "--total-steps"),
    (["--num-seeds", "0"], "--num-seeds"), (["--num-seeds", "5000"], "--num-seeds"),
    (["--max-steps", "0"], "--max-steps"), (["--max-steps", "10000000"], "--max-steps"),
    (["--batch-size", "0"], "--batch-size"), (["--batch-size", str(1 << 21)], "--batch-size"),
    (["--updates-per-iter", "0"], "--updates-per-iter"), (["--updates-per-iter", "5000"], "--updates-per-iter"),
    (["--buffer-size", "0"], "--buffer-size"), (["--chunk-iters", "0"], "--chunk-iters"),
    (["--chunk-iters", "10000000"], "--chunk-iters"), (["--eval-episodes", "0"], "--eval-episodes"),
    (["--eval-episodes", "10000000"], "--eval-episodes"), (["--goal-features", "0"], "--goal-features"),
    (["--goal-features", "100000"], "--goal-features"), (["--policy-delay", "0"], "--policy-delay"),
    (["--goals-per-map", "0"], "--goals-per-map"), (["--goals-per-map", "100000"], "--goals-per-map"),
    (["--seed", "-1"], "--seed"), (["--seed", str(2**31)], "--seed"), (["--procedural-seed", "-3"], "--procedural-seed"),
    (["--min-clearance", "-1"], "--min-clearance"), (["--min-clearance", "101"], "--min-clearance"),
    (["--min-goal-dist", "-5"], "--min-goal-dist"), (["--actor-lr", "0"], "--actor-lr"),
    (["--actor-lr", "inf"], "--actor-lr"),
    (["--critic-lr=-1e-3"], "--critic-lr"), (["--tau", "0"], "--tau"), (["--tau", "1.5"], "--tau"),
    (["--reward-scale", "0"], "--reward-scale"), (["--expl-noise", "-0.1"], "--expl-noise"),
    (["--expl-noise", "100"], "--expl-noise"), (["--target-noise", "-1"], "--target-noise"),
    (["--noise-clip", "-1"], "--noise-clip"), (["--lr-decay", "-1"], "--lr-decay"), (["--lr-decay", "2"], "--lr-decay"),
    (["--action-reg", "-1"], "--action-reg"), (["--max-grad-norm", "0"], "--max-grad-norm"),
    (["--warmup-steps", "-1"], "--warmup-steps"), (["--gamma", "1"], "--gamma"), (["--gamma", "-0.1"], "--gamma"),
    (["--gamma", "nan"], "--gamma"), (["--tau", "inf"], "--tau"), (["--collision-penalty", "-1"], "--collision-penalty"),
    (["--conv", "8x0x1"], "--conv"), (["--conv", "8x3"], "--conv"), (["--conv", "99999x3x1"], "--conv"),
    (["--conv", "8x12x1"], "shrink the 11x11 patch"), (["--hidden", "0"], "--hidden"), (["--hidden", "a,b"], "--hidden"),
    (["--hidden", "100000000"], "--hidden"), (["--policy", "greedy"], "--policy"),
    (["--guidance", "GEODESIC"], "--guidance"),
    (["--procedural", "-2"], "--procedural"), (["--procedural-size", "8"], "--procedural-size"),
    (["--procedural-size", "5000"], "--procedural-size"),
    (["--narrow-mazes", "-1"], "--narrow-mazes"),
    (["--map", "room16.png", "--narrow-mazes", "1", "--resolution", "2"], "generated maps"),
    (["--devices", "-1"], "--devices"),
    (["--disc-count", "1000"], "--disc-count"), (["--disc-count", "4", "--disc-min-count", "5"], "--disc-min-count"),
    (["--disc-count", "2", "--disc-radius", "0"], "--disc-radius"),
    (["--disc-count", "2", "--disc-clearance", "-1"], "--disc-clearance"),
    (["--disc-count", "2", "--disc-speed", "-1"], "--disc-speed"), (["--disc-stop", "0.2"], "add --disc-count"),
    (["--map", "no-such-map.png"], "no-such-map.png"), (["--map", "maps/"], "maps/"),
    (["--num-processes", "-1"], "--num-processes"), (["--coordinator", ":1234"], "--coordinator"),
    (["--coordinator", "host:port"], "--coordinator"), (["--process-id", "3", "--coordinator", "127.0.0.1:1234",
                                                          "--num-processes", "2"], "--process-id"),
    (["--robot-radius", "-0.5"], "--robot-radius"), (["--robot-radius", "9"], "in [0, 8] cells"),
    (["--robot-radius", "1", "--min-clearance", "1"], "needs --min-clearance"),
    (["--robot-drive", "tank"], "--robot-drive"), (["--robot-sensor", "camera"], "--robot-sensor"),
    (["--robot-reverse"], "add --robot-drive diff"), (["--robot-max-turn", "0.3"], "add --robot-drive diff"),
    (["--robot-drive", "diff", "--robot-max-turn", "2"], "--robot-max-turn"),
    (["--robot-max-speed", "1.5"], "--robot-max-speed"), (["--robot-beams", "32"], "add --robot-sensor lidar"),
    (["--robot-sensor", "lidar", "--robot-beams", "2"], "--robot-beams"),
    (["--robot-sensor", "lidar", "--robot-lidar-range", "100"], "--robot-lidar-range"),
    (["--robot-patch-spacing", "0"], "--robot-patch-spacing"),
    (["--robot-sensor", "lidar", "--robot-patch-spacing", "2"], "--robot-patch-spacing"),
    (["--robot-drve", "diff"], "--robot-drve: no such flag; did you mean --robot-drive?"),
    (["--zzz"], "--zzz: no such flag (--help lists them)"), (["--num-envs", "x"], "--num-envs"),
    (["--agents", "64", "--robot-radius", "0.5", "--min-clearance", "1.2"], "too few for --agents 64"),
    (["--fleet", "lifelong"], "add --agents"), (["--resolution", "0.1"], "whole multiple of its 1-pixel cells"),
    (["--resolution", "-1"], "--resolution"), (["--robot-control-period", "nan"], "--robot-control-period"),
    (["--disc-radius", "2"], "--disc-radius changes the moving obstacles' settings"),
    (["--disc-speed", "0.2"], "add --disc-count"), (["--disc-min-count", "2"], "add --disc-count"),
]

EVAL = [
    (["--episodes", "0"], "--episodes"), (["--episodes", "1000000"], "--episodes"), (["--max-steps", "0"], "--max-steps"),
    (["--max-steps", "1000000"], "--max-steps"), (["--paths", "-1"], "--paths"), (["--paths", "5000"], "--paths"),
    (["--gif-episodes", "0"], "--gif-episodes"), (["--gif-episodes", "99"], "--gif-episodes"), (["--seed", "-1"], "--seed"),
    (["--replan-window", "-1"], "--replan-window"), (["--replan-window", "129"], "--replan-window"),
    (["--replan-horizon", "-1"], "--replan-horizon"), (["--replan-horizon", "65"], "--replan-horizon"),
    (["--mppi-samples", "1"], "--mppi-samples"), (["--mppi-horizon", "0"], "--mppi-horizon"),
    (["--mppi-temperature", "0"], "--mppi-temperature"), (["--mppi-noise", "nan"], "--mppi-noise"),
    (["--mppi-w-disc", "-1"], "--mppi-w-disc"), (["--shield-horizon", "5"], "only with --shield"),
    (["--shield-escapes"], "--shield-escapes: only with --shield"),
    (["--shield-retreats"], "--shield-retreats: only with --shield"),
    (["--shield-prioritized"], "--shield-prioritized: only with --shield"),
    (["--shield", "--shield-prioritized"], "--shield-prioritized: only for a fleet (--agents)"),
    (["--shield", "--shield-horizon", "0"], "--shield-horizon"), (["--shield", "--shield-margin", "-1"], "--shield-margin"),
    (["--shield-recover", "10"], "--shield-recover: only with --shield"),
    (["--shield", "--shield-recover", "-1"], "--shield-recover"),
    (["--disc-count", "-1"], "--disc-count"), (["--disc-count", "300"], "--disc-count"),
    (["--disc-count", "1", "--disc-radius", "9"], "--disc-radius"),
    (["--disc-count", "1", "--disc-speed", "5"], "--disc-speed"),
    (["--disc-count", "1", "--disc-clearance", "-2"], "--disc-clearance"),
    (["--disc-count", "1", "--disc-turn", "-1"], "--disc-turn"),
    (["--disc-count", "1", "--disc-tumble", "2"], "--disc-tumble"),
    (["--disc-count", "1", "--disc-stop", "nan"], "--disc-stop"), (["--disc-turn", "0.1"], "add --disc-count"),
    (["--min-clearance", "-1"], "--min-clearance"), (["--min-goal-dist", "inf"], "--min-goal-dist"),
    (["--gif", "anim.png"], "--gif"), (["--gif", "no/such/folder/a.gif"], "--gif"),
    (["--scenarios", "none.scen"], "--scenarios none.scen"), (["--scenarios", "."], "is a directory"),
    (["--map", "nothing.png"], "nothing.png"), (["--map", "maze2.png", "--disc-count", "1", "--disc-radius", "8"],
                                                "no room for a moving obstacle"),
    (["--robot-radius", "8.5"], "in [0, 8] cells"), (["--robot-drive", "walk"], "--robot-drive"),
    (["--robot-reverse"], "add --robot-drive diff"),
    (["--robot-radius", "1.5", "--min-clearance", "1"], "needs --min-clearance"),
    (["--disc-radius", "2"], "--disc-radius changes the moving obstacles' settings"),
    (["--disc-speed", "0.1"], "add --disc-count"), (["--resolution", "0.1"], "whole multiple of its 1-pixel cells"),
    (["--disc-cont", "2"], "did you mean --disc-count?"), (["--resolution", "-1"], "--resolution must be in"),
    (["--robot-control-period", "-1"], "--robot-control-period must be in"),
    (["--checkpoint", "no-such-run"], "no-such-run"), (["--controller", "policy", "--checkpoint", "."], "checkpoint"),
]


@pytest.mark.parametrize("flags,needle", TRAIN, ids=[" ".join(f) for f, _ in TRAIN])
def test_train_refuses(tmp_path, flags, needle):
    out = tmp_path / "o"
    assert_clean_error(inproc("train.py", *TINY, *flags, "--out", str(out)), needle)
    assert not out.exists()


@pytest.mark.parametrize("flags,needle", EVAL, ids=[" ".join(f) for f, _ in EVAL])
def test_eval_refuses(tmp_path, flags, needle):
    base = ["--controller", "follow", "--map", "room16.png", "--episodes", "4", "--out", str(tmp_path / "ev")]
    assert_clean_error(inproc("eval.py", *base, *flags, cwd=str(tmp_path)), needle)
    assert not os.path.exists(tmp_path / "ev")


def crafted(folder, **changes) -> str:
    """A run folder whose checkpoint stores a config with `changes` (None: the key left out) and no state."""
    import dataclasses
    import hashlib
    import json

    from flax import serialization

    from jaxnav.config import PAPER, TrainConfig
    from jaxnav.train import checkpoint
    stored = {**dataclasses.asdict(TrainConfig(**PAPER, map="room16.png")), **changes}
    blocked = np.zeros((16, 16), np.uint8)
    tree = {"config": json.dumps({k: v for k, v in stored.items() if v is not None}),
            "map": {"blocked": blocked, "name": stored["map"]}, "bank": {"0": {"blocked": blocked, "name": stored["map"]}},
            "state": serialization.to_state_dict({}), "extra": "{}"}
    payload = serialization.msgpack_serialize(tree)
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, checkpoint.FILENAME), "wb") as f:
        f.write(checkpoint.MAGIC + hashlib.sha256(payload).digest() + payload)
    return str(folder)


CRAFTED = [({"num_envs": "many"}, "num_envs = 'many'; expected int"), ({"guidance": 3}, "guidance = 3; expected str"),
           ({"td3": 1}, "td3 = 1; expected bool"), ({"gamma": 5.0}, "--gamma must be in [0, 1)"),
           ({"collision_penalty": float("nan")}, "--collision-penalty must be a finite number"),
           ({"hidden": [1, 2]}, "hidden = [1, 2]; expected str")]


@pytest.mark.parametrize("changes,needle", CRAFTED, ids=[str(c) for c, _ in CRAFTED])
def test_a_checkpoint_whose_stored_config_cannot_run_is_one_error(tmp_path, changes, needle):
    """eval.py, --resume and policy.load check a stored config as the flags are checked."""
    from jaxnav.adapters import policy
    from jaxnav.train import checkpoint
    run = crafted(tmp_path / "run", **changes)
    assert_clean_error(inproc("eval.py", "--checkpoint", run, "--map", "room16.png", "--episodes", "4", cwd=str(tmp_path)),
                       needle)
    assert_clean_error(inproc("train.py", "--resume", run), needle)
    with pytest.raises(checkpoint.CheckpointError, match="stored config"):
        policy.load(run)


def test_a_stored_ros_map_is_not_opened_without_map(tmp_path):
    """A checkpoint's map name ending in .yaml is only a name: eval.py without --map uses the stored grid."""
    (tmp_path / "secret.yaml").write_text("image: nothing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    run = crafted(tmp_path / "run", map=str(tmp_path / "secret.yaml"))
    proc = inproc("eval.py", "--checkpoint", run, "--controller", "follow", "--episodes", "2", "--min-clearance", "1",
                  "--min-goal-dist", "2", "--out", str(tmp_path / "ev"), cwd=str(tmp_path))
    assert proc.returncode == 0 and "nothing.pgm" not in proc.stderr and "metres" not in proc.stdout, proc.stderr


@pytest.mark.slow
def test_a_map_the_robot_fits_nowhere_is_one_error(tmp_path):
    img = np.zeros((16, 16), np.uint8)  # black: blocked; one white corridor 2 cells wide
    img[2:14, 7:9] = 255
    Image.fromarray(img).save(tmp_path / "narrow.png")
    out = tmp_path / "o"
    flags = [f for f in TINY if f != "--paper"]
    flags[flags.index("room16.png")] = str(tmp_path / "narrow.png")
    assert_clean_error(inproc("train.py", *flags, "--paper", "--robot-radius", "1", "--min-clearance", "1.8",
                              "--out", str(out)), "fits nowhere")
    assert not out.exists()


def test_the_catalogue_is_long():
    assert len(TRAIN) + len(EVAL) >= 100


@pytest.mark.slow
def test_robot_radius_and_speed_in_metres_on_a_ros_map(tmp_path):
    """--robot-radius-m and --robot-max-speed-m with a ROS map set --robot-radius and --robot-max-speed from
    its resolution (and the control period); refused, one line each, with an image map, with both flags of a
    pair, with maps of two resolutions, a speed without its period and one past a cell a step."""
    from jaxnav.config import TrainConfig
    from jaxnav.train import bank
    img = np.full((24, 24), 254, np.uint8)
    img[[0, -1], :] = img[:, [0, -1]] = 0
    Image.fromarray(img).save(tmp_path / "office.pgm")
    for name, res in (("office", 0.05), ("coarse", 0.1)):
        (tmp_path / f"{name}.yaml").write_text(f"image: office.pgm\nresolution: {res}\norigin: [0, 0, 0]\nnegate: 0\n"
                                               "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    office, coarse = str(tmp_path / "office.yaml"), str(tmp_path / "coarse.yaml")
    cfg = bank.in_cells(TrainConfig(map=office, robot_radius_m=0.025))
    assert cfg.robot_radius == pytest.approx(0.5) and bank.in_cells(TrainConfig(map=office)).robot_radius == 0.0
    cfg = bank.in_cells(TrainConfig(map=office, robot_max_speed_m=0.26, robot_control_period=0.1))
    assert cfg.robot_max_speed == pytest.approx(0.52) and cfg.robot_radius == 0.0
    assert bank.in_cells(TrainConfig(map=office)) == TrainConfig(map=office)
    out = tmp_path / "o"
    flags = [f for f in TINY if f not in ("--map", "room16.png")]
    for extra, needle in [(["--map", "room16.png", "--robot-radius-m", "0.1"], "room16.png is not one"),
                          (["--map", office, "--robot-radius-m", "0.1", "--robot-radius", "1"], "give one of them"),
                          (["--map", office, "--map", coarse, "--robot-radius-m", "0.1"], "resolutions differ"),
                          (["--robot-radius-m", "0.1", "--procedural", "2"], "generated maps"),
                          (["--map", office, "--robot-max-speed-m", "0.2"], "needs --robot-control-period"),
                          (["--map", office, "--robot-max-speed-m", "0.2", "--robot-control-period", "0.1",
                            "--robot-max-speed", "0.5"], "give one of them"),
                          (["--map", office, "--robot-max-speed-m", "1", "--robot-control-period", "0.1"],
                           "is 2 cells a step at 0.05 m cells"),
                          (["--map", "room16.png", "--robot-max-speed-m", "0.2", "--robot-control-period", "0.1"],
                           "room16.png is not one")]:
        assert_clean_error(inproc("train.py", *flags, *extra, "--out", str(out)), needle)
        assert not out.exists()
