"""Evaluate a trained jaxnav agent: `python eval.py --map maze2.png` (see --help)."""
import sys

from jaxnav.cli.eval import main

if __name__ == "__main__":
    sys.exit(main())
