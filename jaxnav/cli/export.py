"""jaxnav-export's logic: a run's greedy policy as an ONNX file, checked under onnxruntime against JAX."""
from __future__ import annotations

import argparse
import os
import sys
import tempfile

from jaxnav.adapters import onnx_export, policy
from jaxnav.config import Parser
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
    return p


def main(argv: list[str] | None = None) -> int:
    ns = parser().parse_args(argv)
    try:
        if not 0 <= ns.check <= 100_000:
            raise ValueError(f"--check must be in [0, 100,000], got {ns.check}")
        if not ns.out.endswith(".onnx"):
            raise ValueError(f"{ns.out}: the output file must end in .onnx")
        folder = os.path.dirname(os.path.abspath(ns.out))
        if not os.path.isdir(folder):
            raise ValueError(f"{ns.out}: no folder {folder}")
        if os.path.isdir(ns.out):
            raise ValueError(f"{ns.out}: is a folder; name the .onnx file")
        try:  # before the conversion, which takes a while
            with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
                pass
        except OSError as e:
            raise ValueError(f"{ns.out}: cannot write in {folder} ({e.strerror})") from None
        loaded = checkpoint.load(ns.run)
        pi = policy.Policy(loaded, ns.seed)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".onnx", dir=folder)
        os.close(fd)
        try:
            onnx_export.export(pi, tmp)
            if ns.check:
                sensor, goal = onnx_export.recorded(pi, loaded.blocked, loaded.map_name, ns.check)
                worst = onnx_export.check(pi, tmp, sensor, goal)
                if not worst <= TOLERANCE:
                    raise ValueError(f"{ns.out}: the ONNX actions differ from JAX's by {worst:.2e} (> {TOLERANCE:g}); "
                                     "not written")
                print(f"checked on {len(goal):,} recorded observations: largest difference from JAX {worst:.1e}")
            os.replace(tmp, ns.out)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
    except (checkpoint.CheckpointError, ImportError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {ns.out} (inputs sensor {list(pi_shape(pi))} and goal, output action)")
    return 0


def pi_shape(pi: policy.Policy) -> tuple:
    """The sensor input's shape, batch first."""
    from jaxnav.env import nav
    from jaxnav.maps.grid import PATCH_SIZE
    return ("B",) + nav.patch_shape(PATCH_SIZE, pi.config.discs_seen, pi.config.robot)


if __name__ == "__main__":
    sys.exit(main())
