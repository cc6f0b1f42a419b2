"""`python tools/ablate.py ARGS` is `fruitnet ablate ARGS` (see `fruitnet ablate --help`)."""

import sys

from fruitnet.cli import tool

main = tool("ablate")

if __name__ == "__main__":
    sys.exit(main())
