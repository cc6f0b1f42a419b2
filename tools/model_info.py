"""`python tools/model_info.py ARGS` is `fruitnet info ARGS` (see `fruitnet info --help`)."""

import sys

from fruitnet.cli import tool

main = tool("info")

if __name__ == "__main__":
    sys.exit(main())
