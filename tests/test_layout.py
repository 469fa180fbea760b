"""The package tree is the architecture: each layer imports only the layers below it, no module imports
itself back through others, and a built wheel holds every subpackage and the maps."""
import ast
import os
import shutil
import subprocess
import sys
import zipfile

import pytest
from helpers import ROOT

PACKAGE = os.path.join(ROOT, "jaxnav")
MAX_LINES = 450
# lowest first; a module may import its own layer and those before it
LAYERS = [{"errors", "extras", "compiler", "plot"}, {"maps"}, {"env"}, {"learn"}, {"config", "config_toml"}, {"control"},
          {"train"}, {"evaluation"}, {"adapters"}, {"cli"}, {"studies"}]


def modules() -> dict[str, str]:
    """Every module of the package: dotted name -> file."""
    out = {}
    for folder, _, files in os.walk(PACKAGE):
        for f in files:
            if f.endswith(".py"):
                rel = os.path.relpath(os.path.join(folder, f), ROOT)[:-3].replace(os.sep, ".")
                out[rel.removesuffix(".__init__")] = os.path.join(folder, f)
    return out


def imports(path: str, known: set[str]) -> set[str]:
    """The package's modules that a file imports, at its top or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in known}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("jaxnav"):
            subs = {f"{node.module}.{a.name}" for a in node.names}
            found |= (subs & known) or ({node.module} & known)
    return found


def layer(module: str) -> int:
    part = module.split(".")[1] if "." in module else ""
    return next((i for i, names in enumerate(LAYERS) if part in names), -1)


def test_every_module_sits_in_a_layer():
    assert [m for m in modules() if m != "jaxnav" and layer(m) < 0] == []


def test_imports_only_run_downward():
    mods = modules()
    upward = [(m, i) for m, path in mods.items() for i in imports(path, set(mods)) if layer(i) > layer(m)]
    assert upward == []


def test_no_module_imports_itself_back():
    mods = modules()
    graph = {m: imports(path, set(mods)) - {m} for m, path in mods.items()}

    def reaches(start, goal, seen):
        return any(n == goal or (n not in seen and not seen.add(n) and reaches(n, goal, seen)) for n in graph[start])

    assert sorted(m for m in graph if reaches(m, m, set())) == []


def test_the_environment_and_the_learner_take_their_own_specs():
    """env/ and learn/ never import the training config: it builds their specs, above both."""
    mods = modules()
    low = {m: imports(path, set(mods)) for m, path in mods.items() if layer(m) <= layer("jaxnav.learn.ddpg")}
    assert sorted(m for m, found in low.items() if "jaxnav.config" in found) == []
    assert layer("jaxnav.config") > layer("jaxnav.learn.ddpg") > layer("jaxnav.env.nav")


def test_every_module_fits_in_a_readers_head():
    """No module of the package is over 450 lines."""
    long = {m: n for m, path in modules().items() if (n := len(open(path).read().splitlines())) > MAX_LINES}
    assert long == {}


def test_the_environment_parameters_are_nested_by_concern():
    """EnvParams holds the map tables, the reward, the discs and the robot as parts, and few fields besides."""
    import dataclasses

    from jaxnav.env.discs import Discs
    from jaxnav.env.params import EnvParams, MapTables, Reward
    from jaxnav.env.robot import Robot
    fields = {f.name: f.type for f in dataclasses.fields(EnvParams)}
    assert len(fields) <= 12
    parts = [fields[k] for k in ("map", "reward", "discs", "robot")]
    assert parts == [c.__name__ for c in (MapTables, Reward, Discs, Robot)]


def test_the_package_says_its_version_and_names_a_missing_extra(monkeypatch):
    import importlib

    import jaxnav
    assert jaxnav.__version__.count(".") == 2
    for module, extra in (("gymnax_env", "gymnax"), ("gymnasium_env", "gymnasium")):
        for name in [n for n in sys.modules if n == extra or n.startswith(extra + ".")]:
            monkeypatch.setitem(sys.modules, name, None)  # as if not installed (its submodules too)
        monkeypatch.setitem(sys.modules, extra, None)
        monkeypatch.delitem(sys.modules, f"jaxnav.adapters.{module}", raising=False)
        with pytest.raises(ModuleNotFoundError) as e:
            importlib.import_module(f"jaxnav.adapters.{module}")
        assert f"pip install 'jaxnav[{extra}]'" in str(e.value) and "\n" not in str(e.value)
    from jaxnav.errors import ConfigError
    from jaxnav.train import records
    monkeypatch.setitem(sys.modules, "tensorboardX", None)
    with pytest.raises(ConfigError, match=r"--tensorboard tb: it needs the tensorboard extra: pip install 'jaxnav\["):
        records.need_tensorboard("tb")


def test_the_checker_sees_an_upward_import(tmp_path):
    """The layer test above would catch a map module importing the trainer."""
    bad = tmp_path / "bad.py"
    bad.write_text("from jaxnav.train import trainer\n")
    found = imports(str(bad), set(modules()))
    assert found == {"jaxnav.train.trainer"} and layer("jaxnav.train.trainer") > layer("jaxnav.maps.grid")


@pytest.mark.slow
def test_a_built_wheel_holds_every_subpackage_and_the_maps(tmp_path):
    """`pip install .` gets the whole tree: build the wheel, install it on its own into a folder and load a
    map by name from there (not from the checkout)."""
    src = tmp_path / "src"  # a copy: building leaves build/ and egg-info behind in the tree it builds
    shutil.copytree(ROOT, src, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", "runs", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis", "docs"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                           str(tmp_path / "dist"), str(src)], capture_output=True, text=True)
    if proc.returncode and "bdist_wheel" in proc.stderr:
        pytest.skip("this setuptools cannot build wheels offline (no 'wheel' package)")
    assert proc.returncode == 0, proc.stderr[-2000:]
    wheel = next((tmp_path / "dist").glob("jaxnav-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = {os.path.relpath(os.path.dirname(p), ROOT).replace(os.sep, "/") for p in modules().values()}
    assert {f"{p}/__init__.py" for p in packages} <= names
    assert {"jaxnav/maps/data/maze2.png", "jaxnav/maps/data/heldout/maze.png", "jaxnav/py.typed"} <= names
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("METADATA"))).decode()
    assert "License-Expression: Apache-2.0" in meta and any(n.endswith("licenses/LICENSE") for n in names)
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    scripts = zipfile.ZipFile(wheel).read(entry).decode()
    assert "jaxnav-train = jaxnav.cli.train:main" in scripts and "jaxnav-eval = jaxnav.cli.eval:main" in scripts
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                   check=True, capture_output=True)
    probe = ("import jaxnav.maps.files as f, jaxnav.studies.experiments, jaxnav.cli.train; "
             "print(f.__file__); print(f.resolve_map_path('maze2.png'))")
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    module, found = out.stdout.split()
    assert module.startswith(str(target)) and found.startswith(str(target)) and os.path.exists(found)
