"""The direction (next-best-view) model of seed 000: checkpoints and the predictor.

A direction model maps the :func:`~fruitnet.active.crop.target_crop` of one fruit to the camera's
next ``steps`` moves (``x, y, z`` each, camera frame: x right, y down, z forward). It trains on
the labels in grid units (``label / label_scale_mm``, 30 mm: one grid step) and
:class:`DirectionPredictor` returns millimetres. Configs and layers:
:mod:`fruitnet.active.direction_model` (:func:`build_direction_model` is re-exported here);
the registered parts: :mod:`fruitnet.active.direction_modules`; ONNX:
:mod:`fruitnet.active.direction_export`.

Checkpoints are fruitnet checkpoints (:mod:`fruitnet.models.checkpoint`: atomic writes,
``weights_only=True`` reads, the same checks) with ``task: "direction"``; their ``model_yaml`` is
the resolved config, which rebuilds the model without the files it was first built from
(``pretrained`` weights are in the state dict). :func:`~fruitnet.models.checkpoint.check_checkpoint`
asks every checkpoint for class names: a direction model has one target, :data:`NAMES`.

Example:
    >>> predictor = DirectionPredictor.from_checkpoint("exp/weights/best.pt")  # doctest: +SKIP
    >>> predictor.predict(rgb, box=[120, 80, 190, 150]).shape  # doctest: +SKIP
    (3, 3)
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fruitnet.active.crop import target_crop, to_tensor
from fruitnet.active.direction_model import (
    DEFAULT_CONFIG,
    TASK,
    DirectionModel,
    build_direction_model,
    load_direction_config,
)
from fruitnet.device import resolve_device
from fruitnet.errors import CheckpointError, ConfigError
from fruitnet.models.checkpoint import load_checkpoint, save_checkpoint

__all__ = [
    "DEFAULT_CONFIG",
    "NAMES",
    "TASK",
    "DirectionModel",
    "DirectionPredictor",
    "OnnxDirection",
    "build_direction_model",
    "checkpoint_task",
    "direction_model_from_checkpoint",
    "load_direction_checkpoint",
    "load_direction_config",
    "save_direction_checkpoint",
]

#: The ``names`` entry of a direction checkpoint (every fruitnet checkpoint carries class names).
NAMES = {0: "target"}


def save_direction_checkpoint(path: str | Path, model: DirectionModel, **extra: Any) -> Path:
    """Atomically write a direction checkpoint (``task: "direction"``, the resolved config,
    the state dict; ``extra`` entries such as ``epoch``, ``metrics``, ``optimizer``)."""
    payload = {
        "task": TASK,
        "model_yaml": model.config(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "names": dict(NAMES),
        "imgsz": model.imgsz,
        "pretrained_from": {str(k): v for k, v in model.pretrained_from().items()},
        **extra,
    }
    return save_checkpoint(path, payload)


def checkpoint_task(path: str | Path) -> str | None:
    """The ``task`` of a fruitnet checkpoint file (``"direction"``; detectors store none), or
    ``None`` for anything that is not a readable checkpoint."""
    if not Path(path).is_file() or str(path).lower().endswith((".yaml", ".yml")):
        return None
    try:
        return load_checkpoint(path).get("task")
    except CheckpointError:
        return None


def load_direction_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a direction checkpoint with fruitnet's safe loader (``weights_only=True``, checked).

    Raises:
        CheckpointError: Unreadable, unsafe, inconsistent, or a detector's checkpoint.
    """
    data = load_checkpoint(path)
    if data.get("task") != TASK:
        raise CheckpointError(
            f"{path}: not a direction-model checkpoint (task {data.get('task', 'detect')!r}); "
            "train one with fruitnet.active.train.train_direction (tools/active.py train)"
        )
    return data


def direction_model_from_checkpoint(data: dict[str, Any] | str | Path) -> DirectionModel:
    """The :class:`DirectionModel` a checkpoint (dict or file) describes, weights loaded, eval.

    Raises:
        CheckpointError: From :func:`load_direction_checkpoint`, or weights that do not fit the
            stored config.
    """
    if not isinstance(data, dict):
        data = load_direction_checkpoint(data)
    where = str(data.get("path") or "checkpoint")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "frozen without pretrained": weights follow
            model = build_direction_model(dict(data["model_yaml"]))
    except ConfigError as err:
        raise CheckpointError(f"{where}: model_yaml cannot be built: {err}") from None
    own = model.state_dict()
    for name, tensor in data["state_dict"].items():
        if name in own and own[name].shape != tensor.shape:
            raise CheckpointError(
                f"{where}: state_dict tensor {name} has shape {list(tensor.shape)} but the model "
                f"built from model_yaml needs {list(own[name].shape)}"
            )
    missing, unexpected = model.load_state_dict(data["state_dict"], strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"{where}: state_dict does not match its model config: missing {list(missing)[:5]}, "
            f"unexpected {list(unexpected)[:5]}"
        )
    return model.float().eval()


class OnnxDirection:
    """An exported direction model (:mod:`fruitnet.active.direction_export`) in ONNX Runtime:
    crops ``[N, 3, S, S]`` float32 → steps ``[N, 3 · steps]`` in mm; the crop settings come
    from its metadata.

    Args:
        path: The ``.onnx`` file.
        threads: Intra-op threads (``None``: ONNX Runtime's choice).

    Raises:
        CheckpointError: A file that is not an exported direction model.
    """

    def __init__(self, path: str | Path, threads: int | None = None) -> None:
        from fruitnet.inference.onnx_runtime import ort_session

        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"{path}: ONNX file not found")
        try:
            self.session = ort_session(path, threads)
        except Exception as err:  # noqa: BLE001 (onnxruntime raises its own exception types)
            raise CheckpointError(f"{path}: cannot be loaded by ONNX Runtime ({err})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("task") != TASK:
            raise CheckpointError(
                f"{path}: not an exported direction model (metadata task "
                f"{meta.get('task')!r}); export one with fruitnet export --weights best.pt"
            )
        self.imgsz = int(json.loads(meta["imgsz"])[0])
        self.crop_scale, self.label_scale_mm = (
            float(meta["crop_scale"]),
            float(meta["label_scale_mm"]),
        )
        self.steps = int(meta["steps"])
        self.input_name = self.session.get_inputs()[0].name

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self.input_name: np.ascontiguousarray(x, np.float32)})[0]


class DirectionPredictor:
    """A trained direction model on frames: crop per fruit, forward, steps in millimetres.

    Args:
        model: A :class:`DirectionModel` (run by torch, set to eval) or an
            :class:`OnnxDirection` (run by ONNX Runtime: about twice as fast on this CPU,
            ``benchmarks/direction_speed.py``).
        device: Where a torch model runs (``cpu``, ``cuda``, ``0``).
        tta: Test-time augmentation: also predict on the mirrored crop (its ``x`` steps
            negated, as the training flips do) and average the two, at twice the inference
            cost (``benchmarks/active_closed_loop.py --tta`` measures what it buys).

    Example:
        >>> predictor = DirectionPredictor.from_checkpoint("best.onnx")  # doctest: +SKIP
        >>> predictor.predict(rgb, box=[120, 80, 190, 150])  # doctest: +SKIP
        array([[ 29.1,  -2.3,   0.4], [ 27.5,  -1.0,   0.2], [  3.2,   0.1,   0.0]])
    """

    def __init__(
        self,
        model: DirectionModel | OnnxDirection,
        device: str | torch.device = "cpu",
        tta: bool = False,
    ) -> None:
        self.device = resolve_device(device)
        self.tta = bool(tta)
        self.runtime = "onnx" if isinstance(model, OnnxDirection) else "torch"
        self.model = model if self.runtime == "onnx" else model.to(self.device).eval()
        self.imgsz, self.crop_scale = model.imgsz, model.crop_scale
        self.label_scale_mm, self.steps = model.label_scale_mm, model.steps

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        device: str | torch.device = "cpu",
        threads: int | None = None,
        tta: bool = False,
    ) -> DirectionPredictor:
        """Load a direction run's ``weights/best.pt`` (:func:`load_direction_checkpoint`), or
        its ONNX export (``best.onnx``: ONNX Runtime on the CPU, ``threads`` intra-op threads).
        """
        if str(path).lower().endswith(".onnx"):
            return cls(OnnxDirection(path, threads), tta=tta)
        return cls(direction_model_from_checkpoint(path), device, tta)

    def crops(self, images: Sequence[np.ndarray], boxes: Sequence[Any] | None = None) -> np.ndarray:
        """``[N, S, S, 3]`` uint8 target crops (``boxes[i]`` may be ``None``: the whole frame)."""
        boxes = [None] * len(images) if boxes is None else list(boxes)
        if len(boxes) != len(images):
            raise ValueError(f"DirectionPredictor: {len(images)} images but {len(boxes)} boxes")
        return np.stack([target_crop(im, b, self.crop_scale, self.imgsz)
                         for im, b in zip(images, boxes)])  # fmt: skip

    @torch.no_grad()
    def predict_batch(
        self, images: Sequence[np.ndarray], boxes: Sequence[Any] | None = None
    ) -> np.ndarray:
        """Steps for several (frame, box) pairs: ``[N, steps, 3]`` float64 mm, camera frame.

        Args:
            images: ``[H, W, 3]`` uint8 RGB frames (the same frame may repeat, one per fruit).
            boxes: One ``x1, y1, x2, y2`` box (or ``None``) per frame; ``None``: whole frames.
        """
        if len(images) == 0:
            return np.zeros((0, self.steps, 3))
        n = len(images)
        x = to_tensor(self.crops(images, boxes))
        if self.tta:
            x = torch.cat([x, x.flip(-1)])
        if self.runtime == "onnx":
            out = np.asarray(self.model(x.numpy()), np.float64)
        else:
            grid = self.model(x.to(self.device)).float().cpu().numpy()
            out = grid.astype(np.float64) * self.label_scale_mm
        out = out.reshape(len(x), self.steps, 3)
        if self.tta:  # the mirrored crop's steps, mirrored back (x right <-> left)
            mirrored = out[n:] * np.array([-1.0, 1.0, 1.0])
            out = (out[:n] + mirrored) / 2
        return out

    def predict(self, rgb: np.ndarray, box: Sequence[float] | None = None) -> np.ndarray:
        """The next ``steps`` moves ``[steps, 3]`` in mm (row 0: the next move) for the fruit
        in ``box`` (``None``: the whole frame) of the uint8 RGB frame ``rgb``."""
        return self.predict_batch([rgb], [box])[0]

    __call__ = predict
