"""The official YOLOX 0.3.0 model code (Megvii, pip sdist ``yolox==0.3.0``) as a numeric oracle.

Only the plain-Python ``yolox/models`` package is used, with the two helpers it imports from
``yolox/utils`` (``bboxes_iou``, ``meshgrid``) and a stand-in for ``loguru``'s ``logger``; nothing
of it is copied into fruitnet. The sdist is looked up at ``$FRUITNET_YOLOX_SDIST`` or
``${FRUITNET_HOME:-~/.cache/fruitnet}/ref/yolox-0.3.0.tar.gz`` (``.ci/run`` downloads it there with
``pip download --no-deps --no-build-isolation yolox==0.3.0``; its ``setup.py`` imports torch);
:func:`load` skips the calling test when it is absent.

Load it with :func:`importlib.util.spec_from_file_location` (``tests/`` is not a package) and call
:func:`build_official` for an exp-initialised model (BatchNorm eps 1e-3 / momentum 0.03, prior
bias 0.01, as ``yolox/exp/yolox_base.py`` ``get_model``), :func:`state_dict_for_fruitnet` for its
weights under fruitnet's names.
"""

from __future__ import annotations

import atexit
import functools
import importlib.util
import os
import re
import shutil
import sys
import tarfile
import tempfile
import types
from pathlib import Path

import pytest
import torch
import torch.nn as nn

VERSION = "0.3.0"
SDIST = f"yolox-{VERSION}.tar.gz"
#: depth, width, depthwise of the official exps (exps/default/yolox_{nano,tiny,s}.py).
SCALES = {"nano": (0.33, 0.25, True), "tiny": (0.33, 0.375, False), "s": (0.33, 0.50, False)}
PACKAGE = "_yolox_ref"  # imported under its own name, never shadowing a real ``yolox``


def sdist_path() -> Path:
    """Where the sdist is expected (it may not exist)."""
    if os.environ.get("FRUITNET_YOLOX_SDIST"):
        return Path(os.environ["FRUITNET_YOLOX_SDIST"]).expanduser()
    home = Path(os.environ.get("FRUITNET_HOME", "~/.cache/fruitnet")).expanduser()
    return home / "ref" / SDIST


def load() -> types.SimpleNamespace:
    """The official ``models`` modules (``network_blocks``, ``yolo_pafpn``, ``yolo_head``, ...),
    or a skip of the calling test with the reason."""
    path = sdist_path()
    if not path.is_file():
        pytest.skip(
            f"YOLOX {VERSION} reference sdist not found at {path}; fetch it with "
            f"`python -m pip download --no-deps --no-build-isolation yolox=={VERSION} "
            f"-d {path.parent}` "
            "(or set FRUITNET_YOLOX_SDIST)"
        )
    return _load(str(path))


@functools.lru_cache(maxsize=1)
def _load(path: str) -> types.SimpleNamespace:
    root = Path(tempfile.mkdtemp(prefix="yolox_ref_")) / PACKAGE
    atexit.register(shutil.rmtree, root.parent, True)
    (root / "models").mkdir(parents=True)
    (root / "utils").mkdir()
    wanted = re.compile(rf"yolox-{VERSION}/yolox/(models/\w+\.py|utils/(boxes|compat)\.py)$")
    with tarfile.open(path) as tar:
        for member in tar.getmembers():
            match = wanted.match(member.name)
            if match and member.isfile():
                text = tar.extractfile(member).read().decode()
                (root / match.group(1)).write_text(text.replace("from yolox.", f"from {PACKAGE}."))
    (root / "__init__.py").write_text("")
    (root / "utils" / "__init__.py").write_text(
        "from .boxes import bboxes_iou\nfrom .compat import meshgrid\n"
    )
    if "loguru" not in sys.modules and importlib.util.find_spec("loguru") is None:
        sys.modules["loguru"] = types.SimpleNamespace(logger=types.SimpleNamespace(error=print))
    sys.path.insert(0, str(root.parent))
    try:
        names = ("network_blocks", "darknet", "yolo_pafpn", "yolo_head", "yolox")
        modules = {n: importlib.import_module(f"{PACKAGE}.models.{n}") for n in names}
    finally:
        sys.path.remove(str(root.parent))
    return types.SimpleNamespace(**modules)


def build_official(scale: str, nc: int) -> nn.Module:
    """``YOLOX(YOLOPAFPN, YOLOXHead)`` of one scale, initialised as the official exps do."""
    ref = load()
    depth, width, depthwise = SCALES[scale]
    backbone = ref.yolo_pafpn.YOLOPAFPN(depth, width, depthwise=depthwise)
    head = ref.yolo_head.YOLOXHead(nc, width, depthwise=depthwise)
    model = ref.yolox.YOLOX(backbone, head)
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eps, m.momentum = 1e-3, 0.03
    model.head.initialize_biases(1e-2)
    return model


# Official sub-module prefix → fruitnet layer prefix (configs/models/yolox.yaml).
_BODY = {
    "backbone.backbone.stem.": "model.0.",
    "backbone.backbone.dark2.0.": "model.1.",
    "backbone.backbone.dark2.1.": "model.2.",
    "backbone.backbone.dark3.0.": "model.3.",
    "backbone.backbone.dark3.1.": "model.4.",
    "backbone.backbone.dark4.0.": "model.5.",
    "backbone.backbone.dark4.1.": "model.6.",
    "backbone.backbone.dark5.0.": "model.7.",
    "backbone.backbone.dark5.1.": "model.8.",
    "backbone.backbone.dark5.2.": "model.9.",
    "backbone.lateral_conv0.": "model.10.",
    "backbone.C3_p4.": "model.13.",
    "backbone.reduce_conv1.": "model.14.",
    "backbone.C3_p3.": "model.17.",
    "backbone.bu_conv2.": "model.18.",
    "backbone.C3_n3.": "model.20.",
    "backbone.bu_conv1.": "model.21.",
    "backbone.C3_n4.": "model.23.",
    "head.": "model.24.",
}
# Inside a block: CSPLayer conv1/2/3 → cv1/2/3, Bottleneck conv1/2 → cv1/cv2, SPPBottleneck
# conv1/conv2 → cv1/cv2 (SPPF), Focus conv → conv.
_INNER = ((r"\.conv([123])\.", r".cv\1."), (r"(m\.\d+)\.conv([12])\.", r"\1.cv\2."))


def fruitnet_key(key: str) -> str:
    """An official state-dict key under fruitnet's name for the same tensor."""
    prefix = next((p for p in _BODY if key.startswith(p)), None)
    if prefix is None:
        raise KeyError(f"no fruitnet layer for official key {key!r}")
    rest = key[len(prefix) :]
    if prefix != "head.":  # the head's modules carry YOLOX's names
        for pattern, repl in _INNER:
            rest = re.sub(pattern, repl, "." + rest)[1:]
    return _BODY[prefix] + rest


def state_dict_for_fruitnet(official: nn.Module) -> dict[str, torch.Tensor]:
    """The official model's state dict under fruitnet's keys."""
    return {fruitnet_key(k): v for k, v in official.state_dict().items()}
