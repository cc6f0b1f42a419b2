"""Label-scan cache: a JSON file next to the labels, keyed by a hash of the files it describes.

The key hashes every image and label path with its size and modification time (plus ``nc`` and
the cache format version), so touching, replacing, adding or removing any file invalidates it. The
file is JSON (no pickle): loading it never executes anything.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

#: 2: records carry ``amodal_segments`` and polygon checks have their own issue kinds.
CACHE_VERSION = 2
#: ``labels/train`` -> ``labels/train.fruitnet-cache.json`` (Ultralytics owns ``.cache``).
CACHE_SUFFIX = ".fruitnet-cache.json"
LOGGER = logging.getLogger("fruitnet.data")


def files_hash(paths: list[str | Path], extra: str = "") -> str:
    """SHA-256 over ``path, size, mtime_ns`` of each file (``missing`` for absent ones)."""
    h = hashlib.sha256(f"v{CACHE_VERSION}|{extra}".encode())
    for p in paths:
        try:
            st = os.stat(p)
            h.update(f"{p}|{st.st_size}|{st.st_mtime_ns}\n".encode())
        except OSError:
            h.update(f"{p}|missing\n".encode())
    return h.hexdigest()


def load_cache(cache_file: Path, key: str) -> dict | None:
    """The cached payload when ``cache_file`` exists and was written for ``key``, else ``None``."""
    try:
        data = json.loads(Path(cache_file).read_text())
    except (OSError, ValueError):
        return None
    if (
        not isinstance(data, dict)
        or data.get("version") != CACHE_VERSION
        or data.get("hash") != key
    ):
        return None
    return data.get("payload")


def save_cache(cache_file: Path, key: str, payload: dict) -> bool:
    """Write the cache atomically (temp file + rename); returns ``False`` when not writable."""
    cache_file = Path(cache_file)
    tmp = cache_file.with_name(f".{cache_file.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps({"version": CACHE_VERSION, "hash": key, "payload": payload}))
        os.replace(tmp, cache_file)
        return True
    except OSError as err:
        LOGGER.warning("label cache not written to %s (%s)", cache_file, err)
        tmp.unlink(missing_ok=True)
        return False
