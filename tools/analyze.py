"""`python tools/analyze.py ARGS` runs `fruitnet analyze ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("analyze")

if __name__ == "__main__":
    sys.exit(main())
