"""Train on Door: ``python -m experiments.door --seeds 5`` (D-SPEAR, the paper's protocol; --help for flags)."""
import sys

if __name__ == "__main__":
    # Imported only when run: host env workers (spawned) import this module again, and need none of the CLI.
    from experiments.cli import main

    sys.exit(main(env="Door"))
