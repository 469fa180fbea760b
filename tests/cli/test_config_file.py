"""--config FILE (TOML, keyed by the flags' names) and --dump-config, which writes such a file; --help by
topic."""
import pytest
from helpers import assert_clean_error, inproc
from test_bad_inputs import crafted

from jaxnav import config, config_toml
from jaxnav.config import TrainConfig


def dumped(*flags, cwd) -> str:
    proc = inproc("train.py", *flags, "--dump-config", cwd=cwd)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    return proc.stdout


def test_a_dumped_config_runs_as_it_was_and_flags_override_it(tmp_path):
    flags = ["--map", "maze2.png", "--disc-count", "4", "--robot-radius", "0.5", "--min-clearance", "1.5", "--td3"]
    text = dumped(*flags, cwd=str(tmp_path))
    assert 'map = "maze2.png"' in text and "disc-count = 4" in text and "td3 = true" in text
    (tmp_path / "run.toml").write_text(text)
    assert dumped("--config", "run.toml", cwd=str(tmp_path)) == text
    over = dumped("--config", "run.toml", "--disc-count", "2", "--map", "train.png", cwd=str(tmp_path))
    assert "disc-count = 2" in over and 'map = "train.png"' in over and "td3 = true" in over
    (tmp_path / "some.toml").write_text('num_envs = 64\nactor-lr = 1\nmap = ["maze2.png", "train.png"]\nobstacles = 3\n')
    # _ or -, an int where a float is due, a list of maps, an old name
    cfg = config_toml.read_toml(str(tmp_path / "some.toml"))
    assert cfg == {"num_envs": 64, "actor_lr": 1.0, "map": "maze2.png,train.png", "disc_count": 3}
    assert isinstance(cfg["actor_lr"], float)


def test_a_stored_run_dumps_its_config(tmp_path):
    run = crafted(tmp_path / "run", disc_count=3, robot_radius=0.4, min_clearance=1.5)
    assert "disc-count = 3" in dumped("--resume", run, cwd=str(tmp_path))


@pytest.mark.parametrize("text,needle", [
    ("num-env = 4\n", "no setting num-env; did you mean num-envs?"), ('num-envs = "4"\n', "num_envs = '4'; expected int"),
    ("num-envs = \n", "not a TOML file"), ("gamma = 1.5\n", "--gamma must be in [0, 1)"),
    ("td3 = 1\n", "td3 = 1; expected bool"), ("disc-radius = 2.0\n", "add --disc-count")])
def test_a_bad_config_file_is_one_error(tmp_path, text, needle):
    (tmp_path / "bad.toml").write_text(text)
    out = tmp_path / "o"
    assert_clean_error(inproc("train.py", "--config", str(tmp_path / "bad.toml"), "--out", str(out)), needle)
    assert not out.exists()
    assert_clean_error(inproc("train.py", "--config", str(tmp_path / "none.toml")), "none.toml: file not found")


def test_help_is_grouped_by_topic():
    from jaxnav.cli import train as train_cli
    text = train_cli.parser().format_help()
    heads = ["map:", "episodes:", "discs:", "robot:", "fleet:", "learner:", "run:", "hosts"]
    at = [text.index("\n" + h) for h in heads]
    assert at == sorted(at)
    assert {config.topic(f) for f in TrainConfig.__dataclass_fields__} == set(config.TOPICS)
    body = text[text.index("\noptions:"):]  # past the usage lines
    assert body.index("--disc-radius") > body.index("\ndiscs:") and body.index("--gamma") > body.index("\nlearner:")
