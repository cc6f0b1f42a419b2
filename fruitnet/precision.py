"""Numeric precision of training and inference: fp32, bf16 autocast, CUDA fp16 AMP.

One switch (``train.amp``, a predictor's ``half``) means the fastest precision that holds the
accuracy on the device at hand:

* **CUDA**: fp16 autocast with a ``GradScaler`` (``amp: true``, as Ultralytics), or bf16
  autocast without a scaler (``amp: bf16``).
* **CPU with native bf16** (AVX512-BF16 or AMX-BF16, read from the CPU flags): bf16 autocast —
  convolutions and matmuls in bf16 through oneDNN, everything autocast keeps in fp32 in fp32.
* **CPU without it** (AVX2, AVX-512 without BF16): torch emulates bf16, several times slower
  than fp32 (``docs/cpu.md``), so ``amp: true`` trains in fp32 and says so in one line;
  ``amp: bf16`` forces the emulated path (numerics only, never a speed-up).

Losses, the EMA and the optimiser stay fp32 in every mode (the parameters never change dtype),
and heads decode boxes in fp32 (:meth:`fruitnet.heads.base.Head.full_precision`): bf16 keeps
8 mantissa bits, which at 640 px is a 2–4 px box error.

Example:
    >>> import torch
    >>> p = resolve_precision(False, torch.device("cpu"))
    >>> p.name, p.enabled, p.needs_scaler
    ('fp32', False, False)
"""

from __future__ import annotations

import contextlib
import functools
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fruitnet.errors import ConfigError

#: CPU flags (``/proc/cpuinfo``) that give native bf16 arithmetic.
BF16_FLAGS = ("avx512_bf16", "amx_bf16")
NO_BF16 = "this CPU has no native bf16 (AVX512-BF16 / AMX-BF16)"
_NAMES = {"fp32": "fp32", "float32": "fp32", "false": "fp32", "off": "fp32",
          "bf16": "bf16", "bfloat16": "bf16",
          "fp16": "fp16", "float16": "fp16", "half": "fp16"}  # fmt: skip


@functools.lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """The instruction-set flags of this machine's CPU (Linux ``/proc/cpuinfo``; empty
    elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def native_bf16() -> bool:
    """True if this CPU computes bf16 natively (AVX512-BF16 or AMX-BF16).

    Where the CPU flags cannot be read (not Linux), torch's own oneDNN check decides.
    """
    flags = cpu_flags()
    if flags:
        return any(f in flags for f in BF16_FLAGS)
    import torch

    check = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    return bool(check()) if check is not None else False


@dataclass(frozen=True)
class Precision:
    """A resolved precision: what runs, on which device type, and why.

    Attributes:
        name: ``fp32``, ``bf16`` or ``fp16``.
        device_type: ``cpu`` or ``cuda`` (the autocast device type).
        notice: A one-line explanation when the request was changed or is slow (else empty);
            callers print it with their own prefix (``amp:``, ``half:``).
    """

    name: str
    device_type: str
    notice: str = ""

    @property
    def enabled(self) -> bool:
        """True if autocast runs (any precision but fp32)."""
        return self.name != "fp32"

    @property
    def dtype(self) -> Any:
        """The autocast dtype (``torch.float32`` for fp32)."""
        import torch

        return {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}[self.name]

    @property
    def needs_scaler(self) -> bool:
        """True for fp16, whose gradients need a ``GradScaler`` (bf16 has fp32's range)."""
        return self.name == "fp16"

    def autocast(self) -> contextlib.AbstractContextManager:
        """The autocast context of this precision (a no-op for fp32)."""
        import torch

        if not self.enabled:
            return contextlib.nullcontext()
        return torch.autocast(self.device_type, dtype=self.dtype)

    def __str__(self) -> str:
        return self.name if self.name == "fp32" else f"{self.name} autocast"


def resolve_precision(amp: bool | str | None, device: Any) -> Precision:
    """The precision a request means on ``device`` (see the module docstring).

    Args:
        amp: ``True``/``"auto"`` (the fastest that holds accuracy), ``False``/``None``/``"fp32"``,
            ``"bf16"`` or ``"fp16"`` (CUDA only).
        device: A ``torch.device`` (or its name).

    Raises:
        ConfigError: An unknown name, or fp16 on a CPU.
    """
    import torch

    kind = torch.device(device).type
    kind = "cuda" if kind == "cuda" else "cpu"  # mps and others: no autocast here
    if amp is None or amp is False:
        return Precision("fp32", kind)
    if amp is True or (isinstance(amp, str) and amp.strip().lower() in ("auto", "true")):
        if kind == "cuda":
            return Precision("fp16", kind)
        if native_bf16():
            return Precision("bf16", kind)
        return Precision("fp32", kind, f"{NO_BF16}; running in fp32 (emulated bf16 is slower)")
    if not isinstance(amp, str) or amp.strip().lower() not in _NAMES:
        raise ConfigError(f"amp {amp!r}: use true, false, fp32, bf16 or fp16")
    name = _NAMES[amp.strip().lower()]
    if name == "fp16" and kind == "cpu":
        raise ConfigError("amp fp16 needs a CUDA device; on a CPU use bf16 or true")
    if name == "bf16" and kind == "cpu" and not native_bf16():
        return Precision("bf16", kind, f"{NO_BF16}; torch emulates bf16, several times "
                                       "slower than fp32")  # fmt: skip
    return Precision(name, kind)


def tensors_of(tree: Any) -> list:
    """The tensors of a nested list/tuple of tensors (a head's output), in order."""
    import torch

    if isinstance(tree, torch.Tensor):
        return [tree]
    return [t for item in tree for t in tensors_of(item)]


def as_float(tree: Any) -> Any:
    """A tensor or nested list/tuple of tensors (a head's output) with every floating tensor
    in float32 (a no-op for float32 tensors)."""
    import torch

    if isinstance(tree, torch.Tensor):
        return tree.float() if tree.is_floating_point() else tree
    return type(tree)(as_float(item) for item in tree)


def half_precision(device: Any) -> Precision:
    """What ``--half`` means on ``device``: bf16 autocast on a CPU, fp16 on CUDA; the notice of
    an emulated bf16 is printed to stderr (``half: ...``)."""
    import torch

    kind = torch.device(device).type
    precision = resolve_precision("fp16" if kind == "cuda" else "bf16", device)
    if precision.notice:
        print(f"half: {precision.notice}", file=sys.stderr)
    return precision
