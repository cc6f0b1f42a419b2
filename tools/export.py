"""`python tools/export.py ARGS` runs `fruitnet export ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("export")

if __name__ == "__main__":
    sys.exit(main())
