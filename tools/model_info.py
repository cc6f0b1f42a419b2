"""`python tools/model_info.py ARGS` runs `fruitnet info ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("info")

if __name__ == "__main__":
    sys.exit(main())
