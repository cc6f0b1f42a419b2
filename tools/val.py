"""`python tools/val.py ARGS` is `fruitnet val ARGS` (see `fruitnet val --help`)."""

import sys

from fruitnet.cli import tool

main = tool("val")

if __name__ == "__main__":
    sys.exit(main())
