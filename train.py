"""Train a jaxnav agent: `python train.py --num-envs 512` (see --help for every option)."""
import sys

from jaxnav.train_cli import main

if __name__ == "__main__":
    sys.exit(main())
