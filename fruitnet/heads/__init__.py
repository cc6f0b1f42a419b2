"""Detection heads; importing this package registers ``Detect``, ``AnchorDetect``, ``Segment``,
``Proto``, ``v10Detect`` and ``YOLOXHead``.

Each head owns its decode (eval-mode forward) and builds its own loss (``head.build_loss(hyp)``).
"""

from fruitnet.heads.anchors import AnchorDetect
from fruitnet.heads.base import Head
from fruitnet.heads.detect import Detect
from fruitnet.heads.dfl import DFL
from fruitnet.heads.proto import Proto
from fruitnet.heads.segment import Segment
from fruitnet.heads.v10detect import V10Detect
from fruitnet.heads.yolox import YOLOXHead

__all__ = ["DFL", "AnchorDetect", "Detect", "Head", "Proto", "Segment", "V10Detect", "YOLOXHead"]
