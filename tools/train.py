"""`python tools/train.py ARGS` runs `fruitnet train ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("train")

if __name__ == "__main__":
    sys.exit(main())
