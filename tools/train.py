"""`python tools/train.py ARGS` is `fruitnet train ARGS` (see `fruitnet train --help`)."""

import sys

from fruitnet.cli import tool

main = tool("train")

if __name__ == "__main__":
    sys.exit(main())
