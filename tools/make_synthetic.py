"""`python tools/make_synthetic.py ARGS` is `fruitnet synth ARGS` (see `fruitnet synth --help`)."""

import sys

from fruitnet.cli import tool

main = tool("synth")

if __name__ == "__main__":
    sys.exit(main())
