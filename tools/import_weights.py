"""`python tools/import_weights.py ARGS` runs `fruitnet import ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("import")

if __name__ == "__main__":
    sys.exit(main())
