"""`python tools/val.py ARGS` runs `fruitnet val ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("val")

if __name__ == "__main__":
    sys.exit(main())
