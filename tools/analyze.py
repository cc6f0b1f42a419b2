"""`python tools/analyze.py ARGS` is `fruitnet analyze ARGS` (see `fruitnet analyze --help`)."""

import sys

from fruitnet.cli import tool

main = tool("analyze")

if __name__ == "__main__":
    sys.exit(main())
