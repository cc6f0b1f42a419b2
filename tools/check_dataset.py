"""`python tools/check_dataset.py ARGS` runs `fruitnet check ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("check")

if __name__ == "__main__":
    sys.exit(main())
