"""`python tools/predict.py ARGS` is `fruitnet predict ARGS` (see `fruitnet predict --help`)."""

import sys

from fruitnet.cli import tool

main = tool("predict")

if __name__ == "__main__":
    sys.exit(main())
