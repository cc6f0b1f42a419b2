"""Fixtures shared by every test package: the ``tools/`` scripts as modules, one torch thread."""

from __future__ import annotations

import importlib.util
import types
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

TOOLS = Path(__file__).resolve().parents[1] / "tools"


@pytest.fixture(scope="session")
def load_tool() -> Callable[[str], types.ModuleType]:
    """``load_tool("export")`` → ``tools/export.py`` as a module, to call its ``main(argv)``
    in-process (a subprocess would re-import torch; ``tools/`` is not a package)."""

    def load(name: str) -> types.ModuleType:
        spec = importlib.util.spec_from_file_location(f"tool_{name}", TOOLS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small forwards: one thread is faster and immune to OpenMP spinning on a busy machine.

    Use per module: ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``.
    """
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
