"""`python tools/make_synthetic.py ARGS` runs `fruitnet synth ARGS` (see its `--help`)."""

import sys

from fruitnet.cli import tool

main = tool("synth")

if __name__ == "__main__":
    sys.exit(main())
