"""Attention modules (SE, ECA, CoordAtt, CBAM); importing this package registers them."""

from fruitnet.attention.cbam import CBAM
from fruitnet.attention.coord import CoordAtt
from fruitnet.attention.eca import ECA
from fruitnet.attention.se import SE

__all__ = ["CBAM", "ECA", "SE", "CoordAtt"]
