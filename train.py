"""Train a jaxnav agent: `python train.py --num-envs 512` (see --help for every option)."""
import sys

from jaxnav.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
