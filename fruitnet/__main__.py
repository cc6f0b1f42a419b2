"""``python -m fruitnet MODE ...``: the ``fruitnet`` command."""

import sys

from fruitnet.cli import main

if __name__ == "__main__":
    sys.exit(main())
