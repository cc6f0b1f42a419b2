"""Feature blocks; importing this package registers them (Conv, C2f, C3k2, SPPF, C2PSA, ...)."""

from fruitnet.backbones.area_attention import A2C2f, AAttn, ABlock
from fruitnet.backbones.conv import Conv, DWConv
from fruitnet.backbones.csp import C3, Bottleneck, C2f, C3k, C3k2
from fruitnet.backbones.darknet import BaseConv, CSPLayer, Focus
from fruitnet.backbones.faster import C2fFaster, DropPath, FasterBlock, PConv
from fruitnet.backbones.psa import C2PSA, Attention, PSABlock
from fruitnet.backbones.sppf import SPPF
from fruitnet.backbones.v10 import CIB, PSA, C2fCIB, RepVGGDW, SCDown

__all__ = [
    "A2C2f",
    "AAttn",
    "ABlock",
    "Attention",
    "BaseConv",
    "Bottleneck",
    "C2PSA",
    "C2f",
    "C2fCIB",
    "C2fFaster",
    "C3",
    "C3k",
    "C3k2",
    "CIB",
    "CSPLayer",
    "Conv",
    "DWConv",
    "DropPath",
    "FasterBlock",
    "Focus",
    "PConv",
    "PSA",
    "PSABlock",
    "RepVGGDW",
    "SCDown",
    "SPPF",
]
