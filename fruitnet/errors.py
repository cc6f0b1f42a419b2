"""Every error fruitnet raises on purpose, in one place: what can go wrong, by concern.

All derive from :class:`FruitnetError`, so a caller (and the ``fruitnet`` command) can tell an
expected failure with a one-line, user-facing message from a bug. Most are also ``ValueError``
(bad input); :class:`TrainingError` is a ``RuntimeError`` and exits with status 1, not 2.
Each class is re-exported where it is raised (``fruitnet.config.ConfigError``, ...).
"""

from __future__ import annotations

import pickle


class FruitnetError(Exception):
    """Base class of fruitnet's expected errors; ``exit_code`` is what the CLI returns."""

    exit_code = 2


class ConfigError(FruitnetError, ValueError):
    """A config file or override that cannot be used; the message names the file and the fix."""


class ModelConfigError(ConfigError):
    """A model YAML that cannot be built; the message names the file, the layer and the fix."""


class DataConfigError(FruitnetError, ValueError):
    """A data YAML that cannot be used; the message names the file and the key or folder."""


class CheckpointError(FruitnetError, ValueError):
    """A file that is not a readable fruitnet checkpoint."""


class ImportWeightsError(FruitnetError, ValueError):
    """A foreign checkpoint whose tensors cannot be mapped onto the fruitnet model."""


class UnsafeCheckpointError(FruitnetError, pickle.UnpicklingError):
    """A foreign checkpoint whose pickle asks for code outside the allow-list (never executed)."""


class ImageError(FruitnetError, ValueError):
    """An image file that is missing or cannot be decoded."""


class PredictError(ImageError):
    """An image input the predictor cannot use (unreadable file, bad array shape or type)."""


class ExportError(FruitnetError, ValueError):
    """Export input that cannot be used (missing weights, bad sizes, failed checks)."""


class PatchError(FruitnetError, ValueError):
    """A patch that does not apply to the model YAML (the message says which and why)."""


class AblationError(ConfigError):
    """An ablation YAML that cannot be run (the message names the file and the key)."""


class TrainingError(FruitnetError, RuntimeError):
    """Training cannot go on (e.g. a non-finite loss); the message says what and where."""

    exit_code = 1
