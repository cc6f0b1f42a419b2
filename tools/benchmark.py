"""`python tools/benchmark.py ARGS` is `fruitnet benchmark ARGS` (see `fruitnet benchmark --help`)."""

import sys

from fruitnet.cli import tool

main = tool("benchmark")

if __name__ == "__main__":
    sys.exit(main())
