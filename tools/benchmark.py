"""`python tools/benchmark.py ARGS` runs `fruitnet benchmark ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("benchmark")

if __name__ == "__main__":
    sys.exit(main())
