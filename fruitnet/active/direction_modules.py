"""The registered parts of the direction (next-best-view) model: backbones, pooling, the FC head.

Seed 000 maps a frame to the next three camera steps with an ImageNet ResNet-50 (frozen), global
average pooling and three fully connected layers. These parts let a YAML (``configs/active/``)
write that model and its alternatives in the layer-list format of the detectors.

Contract of a *direction part* (what :func:`fruitnet.active.direction.build_direction_model`
relies on, so it never special-cases a class): it is registered with role ``passthrough`` (the
YAML args are its own hyper-parameters), takes its input's channel count as the keyword-only
``in_channels`` (an int, or a list for a list of maps), and states its output's as the attribute
``out_channels`` (an int, or a list when it returns several maps), like torchvision's detection
backbones. A part that reads a file while it is built (``pretrained``) also implements
``resolved_args()``: the arguments that rebuild it without the file, once its weights are in a
checkpoint.

Inputs are RGB in ``[0, 1]`` like the detectors; a backbone that needs another normalisation
(ImageNet's) applies it itself, so the dataset, the predictor and the ONNX graph never do.
"""

from __future__ import annotations

import copy
import warnings
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision.models as tvm

from fruitnet.errors import CheckpointError, ModelConfigError
from fruitnet.models.builder import build_model
from fruitnet.models.checkpoint import load_checkpoint, model_from_checkpoint
from fruitnet.registry import register

__all__ = [
    "ARCHS",
    "DetectorBackbone",
    "DirectionHead",
    "GlobalAvgPool",
    "TorchvisionBackbone",
    "run_graph",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

_RESNET = ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4")
#: torchvision architectures a ``TorchvisionBackbone`` may name: constructor, the children kept
#: as the feature extractor (their state-dict names are torchvision's), output channels.
ARCHS: dict[str, tuple[Callable[..., nn.Module], tuple[str, ...], int]] = {
    "resnet18": (tvm.resnet18, _RESNET, 512),
    "resnet34": (tvm.resnet34, _RESNET, 512),
    "resnet50": (tvm.resnet50, _RESNET, 2048),
    "mobilenet_v3_small": (tvm.mobilenet_v3_small, ("features",), 576),
    "mobilenet_v3_large": (tvm.mobilenet_v3_large, ("features",), 960),
    "efficientnet_b0": (tvm.efficientnet_b0, ("features",), 1280),
}


def _freeze(module: nn.Module) -> None:
    for p in module.parameters():
        p.requires_grad_(False)


def _state_dict_from_file(path: Path) -> dict[str, torch.Tensor]:
    """A torchvision weights file (a state dict, or one wrapped in ``state_dict``/``model``),
    read with ``weights_only=True``."""
    if not path.is_file():
        raise CheckpointError(f"{path}: pretrained weights file not found")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 (arbitrary bytes make torch raise anything)
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"{path}: cannot be read safely as a weights file ({first})"
        ) from None
    for key in ("state_dict", "model"):
        if isinstance(data, Mapping) and isinstance(data.get(key), Mapping):
            data = data[key]
    if not isinstance(data, Mapping) or not all(isinstance(v, torch.Tensor) for v in data.values()):
        raise CheckpointError(f"{path}: not a state dict of tensors (a torchvision weights file)")
    return {str(k).removeprefix("module."): v for k, v in data.items()}


@register("TorchvisionBackbone", role="passthrough", aliases=("TVBackbone",))
class TorchvisionBackbone(nn.Module):
    """A torchvision classification network without its classifier: image → last feature map.

    ``[B, 3, H, W]`` RGB in ``[0, 1]`` → ``[B, C, H/32, W/32]`` (``C = out_channels``: 512 for
    ResNet-18/34, 2048 for ResNet-50, 576/960 for MobileNetV3 small/large, 1280 for
    EfficientNet-B0). ImageNet normalisation is applied inside. ResNet: He et al., CVPR 2016;
    MobileNetV3: Howard et al., ICCV 2019; EfficientNet: Tan & Le, ICML 2019.

    Args:
        arch: One of :data:`ARCHS`.
        pretrained: A local torchvision weights file (e.g. ``resnet50-0676ba61.pth``); ``None``
            starts from random weights. Nothing is ever downloaded.
        frozen: Keep the weights fixed; its BatchNorm layers then stay in eval mode (running
            statistics of the pretrained weights) whatever ``train()`` is called with.
        in_channels: Image channels (3).

    Raises:
        ModelConfigError: An unknown ``arch`` or ``in_channels`` other than 3.
        CheckpointError: A ``pretrained`` file that is missing, unsafe, or not weights of
            ``arch`` (the message names the file and the first missing or mismatched tensor).
    """

    def __init__(
        self,
        arch: str = "resnet18",
        pretrained: str | Path | None = None,
        frozen: bool = False,
        *,
        in_channels: int = 3,
    ) -> None:
        super().__init__()
        if arch not in ARCHS:
            raise ModelConfigError(f"unknown arch {arch!r}; choose one of {', '.join(ARCHS)}")
        if in_channels != 3:
            raise ModelConfigError(f"TorchvisionBackbone takes RGB, got {in_channels} channels")
        build, keep, self.out_channels = ARCHS[arch]
        net = build(weights=None)  # weights come from a local file only
        self.arch, self.frozen, self.pretrained_from = arch, bool(frozen), None
        self.body = nn.Sequential(OrderedDict((name, getattr(net, name)) for name in keep))
        if pretrained is not None:
            self._load(Path(pretrained))
        elif frozen:
            warnings.warn(
                f"TorchvisionBackbone({arch}): frozen without pretrained weights: its features "
                "are random; pass pretrained=PATH (--pretrained) with ImageNet weights",
                stacklevel=2,
            )
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        if self.frozen:
            _freeze(self.body)
            self.body.eval()

    def _load(self, path: Path) -> None:
        state = _state_dict_from_file(path)
        wanted = self.body.state_dict()
        children = dict(self.body.named_children())
        got = {k: v for k, v in state.items() if k.split(".", 1)[0] in children}
        missing = [k for k in wanted if k not in got]
        if missing:
            raise CheckpointError(
                f"{path}: not {self.arch} weights: {len(missing)} of {len(wanted)} backbone "
                f"tensors missing (first: {missing[0]})"
            )
        for key, tensor in got.items():
            if key in wanted and tuple(tensor.shape) != tuple(wanted[key].shape):
                raise CheckpointError(
                    f"{path}: not {self.arch} weights: {key} has shape {list(tensor.shape)}, "
                    f"{self.arch} needs {list(wanted[key].shape)}"
                )
        self.body.load_state_dict({k: got[k] for k in wanted})
        self.pretrained_from = str(path)

    def train(self, mode: bool = True) -> TorchvisionBackbone:
        super().train(mode)
        if self.frozen:
            self.body.eval()  # frozen BatchNorm keeps the pretrained running statistics
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body((x - self.mean) / self.std)

    def resolved_args(self) -> dict[str, Any]:
        """Arguments that rebuild this module without the weights file (weights in the state)."""
        return {"arch": self.arch, "pretrained": None, "frozen": self.frozen}


def run_graph(layers: Sequence[nn.Module], save: set[int], x: Any) -> tuple[Any, list[Any]]:
    """Run layers carrying ``i`` and ``f`` (the builder's attributes) the way
    :class:`~fruitnet.models.model.DetectionModel` does: ``f = -1`` takes the previous output,
    an index or a list of indices the saved outputs of earlier layers.

    Returns:
        The last output and every layer's output (``None`` for layers not in ``save``).
    """
    outputs: list[Any] = []
    for m in layers:
        if m.f != -1:
            f = m.f
            x = outputs[f] if isinstance(f, int) else [x if j == -1 else outputs[j] for j in f]
        x = m(x)
        outputs.append(x if m.i in save else None)
    return x, outputs


@register("DetectorBackbone", role="passthrough")
class DetectorBackbone(nn.Module):
    """The backbone of a trained fruitnet detector: image → its P3, P4, P5 maps (or the last).

    The layers of the detector YAML's ``backbone:`` section with the detector's weights, so the
    features already know fruit. ``[B, 3, H, W]`` RGB in ``[0, 1]`` (what the detector was trained
    on) → with ``features="p345"`` the list of the last maps at strides 8, 16 and 32 (``[B, C_l,
    H/s, W/s]``; ``out_channels`` lists ``C_l``), with ``"last"`` the backbone's last map.
    ``H``, ``W`` must be multiples of 32. The detector: :mod:`fruitnet.models`.

    Args:
        pretrained: A fruitnet detector checkpoint (``runs/train/exp/weights/best.pt``), read
            with fruitnet's safe loader (``weights_only=True``, checked).
        model_yaml: The detector's model config instead of a checkpoint (a resolved mapping,
            what a direction checkpoint stores to rebuild this module, or a name such as
            ``yolov8n.yaml``): the architecture only, random weights.
        features: ``"p345"`` or ``"last"``.
        frozen: Keep the weights fixed (and BatchNorm in eval mode).
        in_channels: Image channels (the detector's).

    Raises:
        ModelConfigError: Neither ``pretrained`` nor ``model_yaml``, an unknown ``features``, or a
            backbone without stride-8/16/32 outputs.
        CheckpointError: An unreadable or inconsistent checkpoint, or a direction checkpoint.
    """

    FEATURES = ("p345", "last")

    def __init__(
        self,
        pretrained: str | Path | None = None,
        model_yaml: Mapping[str, Any] | str | None = None,
        features: str = "p345",
        frozen: bool = True,
        *,
        in_channels: int = 3,
    ) -> None:
        super().__init__()
        if features not in self.FEATURES:
            raise ModelConfigError(f"features must be one of {self.FEATURES}, got {features!r}")
        self.pretrained_from = None
        if pretrained is not None:
            data = load_checkpoint(pretrained)
            if data.get("task") == "direction":
                raise CheckpointError(
                    f"{pretrained}: a direction-model checkpoint; DetectorBackbone needs a "
                    "detector's (fruitnet train)"
                )
            detector = model_from_checkpoint(data)
            self.pretrained_from = str(pretrained)
        elif model_yaml is not None:  # a config name (yolov8n.yaml) or a resolved mapping
            cfg = model_yaml if isinstance(model_yaml, str) else dict(copy.deepcopy(model_yaml))
            detector = build_model(cfg, in_channels=in_channels)
        else:
            raise ModelConfigError(
                "DetectorBackbone needs pretrained: a trained fruitnet detector checkpoint "
                "(--pretrained runs/train/exp/weights/best.pt)"
            )
        config = detector.config()
        n = len(config.get("backbone") or [])
        if n == 0:
            raise ModelConfigError(f"{config.get('yaml_file', 'detector')}: no backbone layers")
        self.layers = nn.ModuleList(list(detector.model)[:n])
        self.save = {j for j in detector.save if j < n}
        self.features, self.frozen, self.detector_yaml = features, bool(frozen), config
        with torch.no_grad():  # (index, channels, height) of every layer on a 256x256 probe
            probe = torch.zeros(1, int(config.get("ch", in_channels)), 256, 256)
            _, maps = run_graph(self.layers, set(range(n)), probe)
        levels = [(i, m.shape[1], m.shape[2]) for i, m in enumerate(maps)]
        if features == "last":
            picked = [levels[-1]]
        else:
            picked = []
            for stride in (8, 16, 32):
                at = [lv for lv in levels if lv[2] * stride == 256]
                if not at:
                    raise ModelConfigError(
                        f"{config.get('yaml_file', 'detector')}: the backbone has no stride-"
                        f"{stride} output for features p345; use features: last"
                    )
                picked.append(at[-1])
        self.levels = [lv[0] for lv in picked]
        self.save |= set(self.levels)
        chans = [int(lv[1]) for lv in picked]
        self.out_channels: int | list[int] = chans[0] if features == "last" else chans
        if self.frozen:
            _freeze(self.layers)
            self.layers.eval()

    def train(self, mode: bool = True) -> DetectorBackbone:
        super().train(mode)
        if self.frozen:
            self.layers.eval()
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor | list[torch.Tensor]:
        last, outputs = run_graph(self.layers, self.save, x)
        return last if self.features == "last" else [outputs[i] for i in self.levels]

    def resolved_args(self) -> dict[str, Any]:
        """Arguments that rebuild this module without the detector checkpoint."""
        return {"pretrained": None, "model_yaml": copy.deepcopy(self.detector_yaml),
                "features": self.features, "frozen": self.frozen}  # fmt: skip


@register("GlobalAvgPool", role="passthrough", aliases=("GAP",))
class GlobalAvgPool(nn.Module):
    """Global average pooling: ``[B, C, H, W]`` → ``[B, C]``; a list of maps → their pooled
    vectors concatenated, ``[B, ΣC]`` (Lin et al., "Network in Network", ICLR 2014).

    Args:
        in_channels: Channels of the input map, or a list for a list of maps.
    """

    def __init__(self, *, in_channels: int | Sequence[int]) -> None:
        super().__init__()
        chans = list(in_channels) if isinstance(in_channels, (list, tuple)) else [in_channels]
        if not chans or not all(isinstance(c, int) and c > 0 for c in chans):
            raise ModelConfigError(f"in_channels must be positive ints, got {in_channels!r}")
        self.out_channels = sum(chans)

    def forward(self, x: torch.Tensor | Sequence[torch.Tensor]) -> torch.Tensor:
        maps = list(x) if isinstance(x, (list, tuple)) else [x]
        pooled = [torch.flatten(F.adaptive_avg_pool2d(m, 1), 1) for m in maps]
        return pooled[0] if len(pooled) == 1 else torch.cat(pooled, 1)


@register("DirectionHead", role="passthrough")
class DirectionHead(nn.Module):
    """Fully connected layers: feature vector ``[B, C]`` → ``[B, out_features]`` (seed 000: three
    layers 2048 → 512 → 256 → 9, the ``(x, y, z)`` of the next three steps in grid units).

    Args:
        hidden: Widths of the hidden layers (ReLU after each); two give the seed's three layers.
        out_features: Outputs (3 per step).
        dropout: Dropout before each hidden layer's successor (0: none).
        in_channels: Length of the input vector.
    """

    def __init__(
        self,
        hidden: Sequence[int] = (512, 256),
        out_features: int = 9,
        dropout: float = 0.0,
        *,
        in_channels: int,
    ) -> None:
        super().__init__()
        if not isinstance(in_channels, int) or in_channels <= 0:
            raise ModelConfigError(
                f"DirectionHead takes a feature vector (one int in_channels), got {in_channels!r}"
                "; put GlobalAvgPool before it"
            )
        widths = [in_channels, *[int(h) for h in hidden]]
        if any(w <= 0 for w in widths) or not isinstance(out_features, int) or out_features <= 0:
            raise ModelConfigError(
                f"hidden {list(hidden)} and out_features {out_features!r} must be positive ints"
            )
        if not 0.0 <= float(dropout) < 1.0:
            raise ModelConfigError(f"dropout must be in [0, 1), got {dropout!r}")
        layers: list[nn.Module] = []
        for a, b in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(a, b), nn.ReLU(inplace=True)]
            if dropout:
                layers.append(nn.Dropout(float(dropout)))
        layers.append(nn.Linear(widths[-1], out_features))
        self.fc = nn.Sequential(*layers)
        self.out_channels = out_features

    def init_bias(self, mean: torch.Tensor) -> None:
        """Start the output at ``mean`` (the training labels' mean): before the first step the
        model predicts the mean-label baseline instead of zero."""
        last = self.fc[-1]
        with torch.no_grad():
            last.bias.copy_(torch.as_tensor(mean, dtype=last.bias.dtype).reshape(last.bias.shape))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 2:
            raise ValueError(
                f"DirectionHead expects a [B, C] feature vector, got shape {list(x.shape)}; "
                "put GlobalAvgPool before it"
            )
        return self.fc(x)
