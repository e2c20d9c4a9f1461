"""Train on Door: ``python -m experiments.door --seeds 5`` (D-SPEAR, the paper's protocol; --help for flags)."""
import sys

from experiments.cli import main

if __name__ == "__main__":
    sys.exit(main(env="Door"))
