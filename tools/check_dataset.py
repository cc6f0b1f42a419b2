"""`python tools/check_dataset.py ARGS` is `fruitnet check ARGS` (see `fruitnet check --help`)."""

import sys

from fruitnet.cli import tool

main = tool("check")

if __name__ == "__main__":
    sys.exit(main())
