"""One name for each thing: the specs' fields are the config's fields and the flags, by a prefix alone;
the flags' old names still work, with a note, and old checkpoints read back."""
import argparse
import dataclasses
import hashlib
import json

import numpy as np
from flax import serialization

from jaxnav import config
from jaxnav.cli import eval as eval_cli
from jaxnav.config import RENAMED, TrainConfig
from jaxnav.env import discs, robot
from jaxnav.env.discs import Discs
from jaxnav.env.robot import Robot
from jaxnav.train import checkpoint

FIELDS = {f.name for f in dataclasses.fields(TrainConfig)}


def test_every_spec_field_is_a_config_field_and_a_flag():
    for spec, module in ((Discs, discs), (Robot, robot)):
        for f in dataclasses.fields(spec):
            field = module.PREFIX + f.name
            assert field in FIELDS, field
            assert getattr(TrainConfig, field) == f.default, field  # one default, too
            assert module.flag(f.name) == "--" + field.replace("_", "-")
    assert TrainConfig().discs == Discs() and TrainConfig().robot == Robot()


def test_a_config_round_trips_through_its_specs():
    cfg = TrainConfig(disc_count=8, disc_turn=0.3, robot_radius=0.5, robot_drive="diff", robot_max_accel=0.2)
    assert cfg.discs == Discs(count=8, turn=0.3) and cfg.robot == Robot(radius=0.5, drive="diff", max_accel=0.2)
    assert TrainConfig().with_discs(cfg.discs).with_robot(cfg.robot) == cfg
    spec = cfg.learner
    assert (spec.robot, spec.discs_seen, spec.updates) == (cfg.robot, 8, cfg.iterations * cfg.updates_per_iter)


def test_old_flag_names_set_the_new_fields_with_a_note(capsys):
    p = argparse.ArgumentParser()
    config.add_arguments(p)
    ns = p.parse_args(["--obstacles", "3", "--obstacle-turn", "0.2", "--drive", "diff", "--reverse", "--beams", "16"])
    cfg = config.from_args(ns)
    assert (cfg.disc_count, cfg.disc_turn, cfg.robot_drive, cfg.robot_reverse, cfg.robot_beams) == (3, 0.2, "diff", True, 16)
    err = capsys.readouterr().err.splitlines()
    assert "note: --obstacles is now --disc-count; the old name goes in the next release" in err and len(err) == 5
    assert "--obstacles" not in p.format_help() and "--disc-count" in p.format_help()  # hidden from --help
    ns = eval_cli.parser().parse_args(["--obstacle-radius", "1.5", "--sensor", "lidar"])
    assert (ns.disc_radius, ns.robot_sensor) == (1.5, "lidar")
    assert eval_cli.parser().parse_args([]).disc_radius is None  # unset: the checkpoint's


def test_every_old_name_maps_to_a_field():
    assert set(RENAMED.values()) <= FIELDS and not set(RENAMED) & FIELDS


def test_a_checkpoint_written_under_the_old_names_reads_back(tmp_path):
    before = {new: old for old, new in RENAMED.items()}
    stored = dataclasses.asdict(TrainConfig(disc_count=4, robot_drive="diff", robot_radius=0.3))
    old = {before.get(k, k): v for k, v in stored.items()}
    assert old["obstacles"] == 4 and old["drive"] == "diff" and "disc_count" not in old
    blocked = np.zeros((4, 4), np.uint8)
    tree = {"config": json.dumps(old), "map": {"blocked": blocked, "name": "m.png"},
            "bank": {"0": {"blocked": blocked, "name": "m.png"}}, "state": serialization.to_state_dict({}),
            "extra": "{}"}
    payload = serialization.msgpack_serialize(tree)
    path = tmp_path / checkpoint.FILENAME
    path.write_bytes(checkpoint.MAGIC + hashlib.sha256(payload).digest() + payload)
    cfg = checkpoint.load(str(path)).config
    assert (cfg.disc_count, cfg.robot_drive, cfg.robot_radius) == (4, "diff", 0.3)
