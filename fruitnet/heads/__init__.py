"""Detection heads; importing this package registers ``Detect``, ``AnchorDetect``, ``Segment`` and
``Proto``.

Each head owns its decode (eval-mode forward) and builds its own loss (``head.build_loss(hyp)``).
"""

from fruitnet.heads.anchors import AnchorDetect
from fruitnet.heads.base import Head
from fruitnet.heads.detect import Detect
from fruitnet.heads.dfl import DFL
from fruitnet.heads.proto import Proto
from fruitnet.heads.segment import Segment

__all__ = ["DFL", "AnchorDetect", "Detect", "Head", "Proto", "Segment"]
