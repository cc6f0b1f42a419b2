"""The ``fruitnet`` command: ``fruitnet MODE ARGS`` (Ultralytics' ``yolo MODE ...`` habit).

One module per subcommand, each with ``add_arguments(parser)`` and ``run(args) -> int``; this
package builds the parser and owns the one error path: an expected error
(:class:`~fruitnet.errors.FruitnetError`, a bad value or a missing file) prints
``error: <message>`` on stderr and exits with status 2 (1 for a failed training);
``FRUITNET_DEBUG=1`` shows the traceback instead. ``tools/*.py`` are thin shims over
:func:`main`, so ``python tools/train.py ...`` equals ``fruitnet train ...``.

Nothing here imports torch at module level: :func:`main` applies
:func:`fruitnet.device.configure_cpu` first, while OpenMP settings can still take effect.
"""

from fruitnet.cli.app import COMMANDS, build_parser, main, tool

__all__ = ["COMMANDS", "build_parser", "main", "tool"]
