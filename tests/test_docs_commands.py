"""Every train.py and eval.py command written in README.md and docs/ runs as written: its flags exist, take
the values given, pass the CLIs' checks, and the maps it names are there. (Whether it gives the figure
beside it takes the run itself; docs/testing.md says which were rerun.)"""
import glob
import os
import re
import shlex

import pytest
from helpers import ROOT

from jaxnav import config
from jaxnav.cli import eval as eval_cli
from jaxnav.cli import train as train_cli
from jaxnav.maps.files import resolve_map_path

# a command with one of these is a template (a shell loop's variable, a choice, an option in brackets,
# a name standing for the reader's own)
TEMPLATE = re.compile(r"\$|\[|\||\.\.\.|\b(S|K|M|H|RUN|NAME_OR_PATH|DIR|FILE)\b")


def written_commands() -> list[tuple[str, str, str]]:
    """(file, script, its arguments) for every `python train.py ...` and `python eval.py ...` in a fenced
    block's line or an inline code span of the README and docs/."""
    found = []
    for path in [os.path.join(ROOT, "README.md")] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md"))):
        text = open(path).read()
        blocks = re.findall(r"```[a-z]*\n(.*?)```", text, re.S)
        spans = re.findall(r"`([^`]+)`", re.sub(r"```[a-z]*\n.*?```", "", text, flags=re.S))
        for line in [ln for b in blocks for ln in b.splitlines()] + [s.replace("\n", " ") for s in spans]:
            for m in re.finditer(r"python (train\.py|eval\.py)([^;&#>)]*)", line):
                found.append((os.path.relpath(path, ROOT), m.group(1), m.group(2).strip()))
    return found


COMMANDS = [c for c in written_commands() if not TEMPLATE.search(c[2]) and "--config" not in c[2]]


def test_the_docs_hold_commands_to_check():
    assert len(COMMANDS) >= 25 and {s for _, s, _ in COMMANDS} == {"train.py", "eval.py"}


@pytest.mark.parametrize("doc,script,args", COMMANDS, ids=[f"{d}: {s} {a}" for d, s, a in COMMANDS])
def test_a_written_command_parses_and_passes_the_checks(doc, script, args, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the relative --out and --gif folders of a command exist nowhere yet
    argv = shlex.split(args)
    try:
        if script == "train.py":
            cfg = config.validate(config.from_args(train_cli.parse(argv)))
            maps = cfg.map_names if cfg.map else []
        else:
            ns = eval_cli.parser().parse_args(argv)
            eval_cli.check(ns)
            maps = [ns.map] if ns.map else []
    except SystemExit as e:  # argparse: --help (0), or an unknown flag or a bad value
        if e.code == 0:
            return
        pytest.fail(f"{doc}: python {script} {args}: argparse exit {e.code}")
    except (config.ConfigError, ValueError) as e:
        pytest.fail(f"{doc}: python {script} {args}: {e}")
    for name in maps:
        assert os.path.exists(resolve_map_path(name)), f"{doc}: python {script} {args}: no map {name}"
