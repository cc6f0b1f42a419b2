"""`python tools/ablate.py ARGS` runs `fruitnet ablate ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("ablate")

if __name__ == "__main__":
    sys.exit(main())
