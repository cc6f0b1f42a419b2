"""`python tools/import_weights.py ARGS` is `fruitnet import ARGS` (see `fruitnet import --help`)."""

import sys

from fruitnet.cli import tool

main = tool("import")

if __name__ == "__main__":
    sys.exit(main())
