"""The batched Monte Carlo benchmark: ``python -m jaxleg montecarlo`` with the same options.

    python benchmarks/monte_carlo.py --legs 65536 --chunk 16384 --dtype float32 --out runs/mc

Prints leg plant steps per second, compile time and the convergence statistics, and writes
DIR/summary.json (with device, dtype and versions), montecarlo.png and the chunk files.
"""

import sys

from jaxleg.cli import main

if __name__ == "__main__":
    sys.exit(main(["montecarlo", *sys.argv[1:]]))
