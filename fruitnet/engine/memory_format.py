"""``train.channels_last``: the memory format training runs in, measured where it is ``auto``.

Whether channels-last beats contiguous NCHW depends on the CPU, the precision and the model
(``docs/cpu.md``: on the 2-core AVX2 VM channels-last trains YOLOv8n faster in fp32; on an AMX
machine it was twice as slow in fp32 and slightly slower in bf16). ``auto`` times a few
forward + backward passes of a copy of the model in both formats (interleaved, best of each) and
keeps the faster. The answer is cached per machine, torch version, model, size, batch,
precision and threads under ``$FRUITNET_HOME/probes/``, so repeated runs of one experiment on
one machine use the same format (the formats round differently: a run is only reproducible in
one format).
"""

from __future__ import annotations

import copy
import hashlib
import json
import platform
import time
from typing import Any

import torch
import torch.nn as nn

from fruitnet.data.cache import load_cache, save_cache
from fruitnet.data.synthetic.default import fruitnet_home
from fruitnet.errors import ConfigError
from fruitnet.precision import Precision, as_float, tensors_of

PROBE_BATCH = 4
PROBE_ROUNDS = 3


def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8", errors="replace"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def probe_key(model_yaml: Any, imgsz: int, batch: int, precision: Precision, threads: int) -> str:
    """Cache key of one probe: machine, torch, model graph, input, precision, threads."""
    text = json.dumps(
        [_cpu_name(), torch.__version__, model_yaml, imgsz, batch, precision.name,
         precision.device_type, threads],
        sort_keys=True, default=str,
    )  # fmt: skip
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def time_formats(
    model: nn.Module, imgsz: int, precision: Precision, batch: int = PROBE_BATCH,
    rounds: int = PROBE_ROUNDS,
) -> dict[str, float]:  # fmt: skip
    """Best forward + backward seconds of a copy of ``model`` (train mode) on a fixed random
    ``[batch, 3, imgsz, imgsz]`` input, per format ``{"contiguous": s, "channels_last": s}``.

    The copy keeps the caller's model and its BatchNorm statistics untouched, and the input
    comes from a private generator, so the run's random stream is not consumed.
    """
    device = next(model.parameters()).device
    probe = copy.deepcopy(model).train()
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(batch, 3, imgsz, imgsz, generator=gen).to(device)
    formats = {"contiguous": torch.contiguous_format, "channels_last": torch.channels_last}
    best = {name: float("inf") for name in formats}
    for r in range(rounds + 1):  # round 0 warms both formats up
        for name, fmt in formats.items():
            probe.to(memory_format=fmt)
            xx = x.contiguous(memory_format=fmt)
            t0 = time.perf_counter()
            with precision.autocast():
                out = probe(xx)
            sum(t.sum() for t in tensors_of(as_float(out))).backward()
            probe.zero_grad(set_to_none=True)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            if r:
                best[name] = min(best[name], time.perf_counter() - t0)
    return best


def choose_channels_last(
    setting: bool | str, model: nn.Module, *, imgsz: int, batch: int, precision: Precision,
    model_yaml: Any, threads: int,
) -> tuple[bool, str]:  # fmt: skip
    """The format to train in and how it was decided (for the run header).

    Args:
        setting: ``true``, ``false`` or ``"auto"`` (module docstring).

    Returns:
        ``(channels_last, reason)``, e.g. ``(True, "probed: 412 vs 530 ms")``.

    Raises:
        ConfigError: A setting that is none of those.
    """
    if isinstance(setting, bool):
        return setting, "set"
    if str(setting).strip().lower() != "auto":
        raise ConfigError(f"train.channels_last {setting!r}: use true, false or auto")
    batch = max(1, min(int(batch), PROBE_BATCH))
    key = probe_key(model_yaml, imgsz, batch, precision, threads)
    cache = fruitnet_home() / "probes" / f"channels_last-{key}.json"
    times = load_cache(cache, key)
    how = "cached probe"
    if times is None:
        times, how = time_formats(model, imgsz, precision, batch), "probed"
        try:
            cache.parent.mkdir(parents=True, exist_ok=True)
            save_cache(cache, key, times)
        except OSError:
            pass  # an unwritable home: probe again next time
    last = times["channels_last"] < times["contiguous"]
    ms = f"{times['channels_last'] * 1e3:.0f} vs {times['contiguous'] * 1e3:.0f} ms"
    return last, f"{how}: channels_last {ms} contiguous, batch {batch}"
