"""Neck fusion blocks; importing this package registers them."""

from fruitnet.necks.concat import Concat

__all__ = ["Concat"]
