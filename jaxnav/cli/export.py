"""jaxnav-export's logic: a run's greedy policy as an ONNX file, checked under onnxruntime against JAX."""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile

from jaxnav.adapters import onnx_export, policy
from jaxnav.config import Parser
from jaxnav.control import shield
from jaxnav.maps.errors import MapError
from jaxnav.maps.files import read_blocked, resolve_map_path
from jaxnav.train import checkpoint

TOLERANCE = 1e-5  # the largest difference from JAX's actions the check accepts


def parser() -> argparse.ArgumentParser:
    p = Parser(prog="jaxnav-export", description="Write a trained jaxnav policy as an ONNX file "
                                "(inputs sensor and goal, output action) and check it against JAX.")
    p.add_argument("run", help="run folder or checkpoint file")
    p.add_argument("out", help="the ONNX file to write, e.g. policy.onnx")
    p.add_argument("--seed", type=int, default=0, help="which seed of the run (default: %(default)s)")
    p.add_argument("--check", type=int, default=1000, help="observations from greedy episodes on the run's first map "
                   "on which the file's actions must equal JAX's within 1e-5 (0: no check; default: %(default)s)")
    p.add_argument("--shield", default=None, metavar="FILE", help="also write the safety shield for one robot as this "
                   ".onnx file (inputs position, drive, centres, previous, proposal; outputs action and changed), "
                   "checked against JAX on --check states")
    p.add_argument("--shield-map", default=None, metavar="MAP", help="--shield: the map it guards (default: the run's "
                   "first map)")
    shield.ShieldSpec.add_flags(p, fleets=False, memory=False)  # the export guards one robot, step by step
    return p


def writable(path: str) -> str:
    """The folder `path` will be written in (ValueError naming the file when it cannot be written)."""
    if not path.endswith(".onnx"):
        raise ValueError(f"{path}: the output file must end in .onnx")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ValueError(f"{path}: no folder {folder}")
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder; name the .onnx file")
    try:  # before the conversion, which takes a while
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as e:
        raise ValueError(f"{path}: cannot write in {folder} ({e.strerror})") from None
    return folder


@contextlib.contextmanager
def written(folder: str, dest: str):
    """A temporary file in `folder` to write; moved onto `dest` (readable as a plain new file would be:
    mkstemp makes it the owner's only) when the block ends without an error, removed either way."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".onnx", dir=folder)
    os.close(fd)
    try:
        yield tmp
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, dest)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def guard_of(ns: argparse.Namespace) -> shield.ShieldSpec | None:
    """The shield the flags ask for (ValueError naming a setting out of range or given without --shield)."""
    if ns.shield is None and ns.shield_map is not None:
        raise ValueError("--shield-map: only with --shield")
    return shield.ShieldSpec.of_flags(ns.shield is not None, ns)


def main(argv: list[str] | None = None) -> int:
    ns = parser().parse_args(argv)
    try:
        if not 0 <= ns.check <= 100_000:
            raise ValueError(f"--check must be in [0, 100,000], got {ns.check}")
        guard = guard_of(ns)
        folder = writable(ns.out)
        shield_folder = writable(ns.shield) if guard is not None else None
        loaded = checkpoint.load(ns.run)
        pi = policy.Policy(loaded, ns.seed)
        with written(folder, ns.out) as tmp:
            onnx_export.export(pi, tmp)
            if ns.check:
                sensor, goal = onnx_export.recorded(pi, loaded.blocked, loaded.map_name, ns.check)
                worst = onnx_export.check(pi, tmp, sensor, goal)
                if not worst <= TOLERANCE:
                    raise ValueError(f"{ns.out}: the ONNX actions differ from JAX's by {worst:.2e} (> {TOLERANCE:g}); "
                                     "not written")
                print(f"checked on {len(goal):,} recorded observations: largest difference from JAX {worst:.1e}")
            if guard is not None:
                write_shield(pi, loaded, ns, guard, shield_folder)
    except (checkpoint.CheckpointError, ImportError, ValueError, OSError, MapError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {ns.out} (inputs sensor {list(pi_shape(pi))} and goal, output action)")
    return 0


def write_shield(pi: policy.Policy, loaded: checkpoint.Loaded, ns: argparse.Namespace, guard: shield.ShieldSpec,
                 folder: str) -> None:
    """Convert and check the shield into --shield (through a temporary file: nothing half-written)."""
    blocked = read_blocked(resolve_map_path(ns.shield_map)) if ns.shield_map else loaded.blocked
    discs = pi.config.discs_seen
    sp = pi.shield_params(blocked, discs, guard)
    with written(folder, ns.shield) as tmp:
        onnx_export.export_shield(sp, discs, tmp)
        if ns.check:
            worst, changed = onnx_export.check_shield(sp, discs, tmp, onnx_export.shield_cases(sp, blocked, discs, ns.check))
            if not worst <= TOLERANCE:
                raise ValueError(f"{ns.shield}: the ONNX shield differs from JAX's by {worst:.2e} (> {TOLERANCE:g}); "
                                 "not written")
            print(f"shield checked on {ns.check:,} states ({changed:,} changed): largest difference from JAX {worst:.1e}")
    names = ", ".join(onnx_export.shield_inputs(sp, discs))
    print(f"wrote {ns.shield} (the shield on {ns.shield_map or loaded.map_name}: inputs {names}; outputs action, changed)")


def pi_shape(pi: policy.Policy) -> tuple:
    """The sensor input's shape, batch first."""
    from jaxnav.env import nav
    from jaxnav.maps.grid import PATCH_SIZE
    return ("B",) + nav.patch_shape(PATCH_SIZE, pi.config.discs_seen, pi.config.robot)


if __name__ == "__main__":
    sys.exit(main())
