"""`python tools/predict.py ARGS` runs `fruitnet predict ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("predict")

if __name__ == "__main__":
    sys.exit(main())
