"""`python tools/export.py ARGS` is `fruitnet export ARGS` (see `fruitnet export --help`)."""

import sys

from fruitnet.cli import tool

main = tool("export")

if __name__ == "__main__":
    sys.exit(main())
