"""fruitnet: perception toolkit for fruit-harvesting robots."""

__version__ = "0.1.0"
