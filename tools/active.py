"""`python tools/active.py ARGS` runs `fruitnet active ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("active")

if __name__ == "__main__":
    sys.exit(main())
