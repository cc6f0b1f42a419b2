"""Every registered module, swept like timm's ``test_models``: shapes, gradients, ONNX export.

The construction examples live in :data:`EXAMPLES`;
:func:`test_every_registered_module_has_an_example` fails as soon as a module is registered
without one, so no new module dodges the sweep.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import torch
import torch.nn as nn

import fruitnet.attention
import fruitnet.backbones
import fruitnet.heads
import fruitnet.necks  # noqa: F401  (registers whatever the necks define)
from fruitnet import registry

# Two non-square sizes, different batch and orientation: a layout bug cannot hide behind H == W.
SIZE_A = (1, 16, 24)
SIZE_B = (2, 24, 16)
# Heads see a feature pyramid of an image this size (strides 8/16/32).
HEAD_IMAGE_A = (1, 32, 64)
HEAD_IMAGE_B = (2, 64, 32)
HEAD_STRIDES = (8, 16, 32)
YOLOV5_ANCHORS = [
    [10, 13, 16, 30, 33, 23],
    [30, 61, 62, 45, 59, 119],
    [116, 90, 156, 198, 373, 326],
]


@dataclass(frozen=True)
class Example:
    """How to build one registered module for the sweep, and what it must output.

    Attributes:
        args: Positional args after the role's channel arguments (the YAML args).
        kwargs: Keyword args.
        channels: Input channels; a tuple gives one input per entry (concat, heads).
        out_channels: For role ``block``: the output channel count passed to the constructor.
        scale: Output spatial size over input spatial size.
        eval_shape: Heads only: ``(batch, cells) → expected eval output shape``.
        raw_per_cell: Heads only: numbers per cell in each raw (training) level map.
        masks: Mask heads only: ``(K, nm)``, the coefficients per anchor and the prototypes
            (their outputs are tuples ``(main, coeffs [B, K, A], protos [B, nm, 2H_0, 2W_0])``).
    """

    args: tuple = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    channels: int | tuple[int, ...] = 32
    out_channels: int | None = None
    scale: float = 1.0
    eval_shape: Callable[[int, int], tuple[int, ...]] | None = None
    raw_per_cell: int | None = None
    masks: tuple[int, int] | None = None


EXAMPLES: dict[str, tuple[Example, ...]] = {
    "A2C2f": (
        Example((1, True, 2, True, 1.2), channels=64, out_channels=64),
        Example((2, False), out_channels=48),
    ),
    "AnchorDetect": (
        Example(
            (2, YOLOV5_ANCHORS),
            channels=(16, 24, 32),
            eval_shape=lambda b, a: (b, 3 * a, 5 + 2),
            raw_per_cell=3 * (5 + 2),
        ),
    ),
    "BaseConv": (
        Example((3, 2), out_channels=48, scale=0.5),
        Example((3, 2, True), out_channels=48, scale=0.5),
    ),
    "Bottleneck": (Example(out_channels=32), Example((False, 1, (1, 3)), out_channels=48)),
    "C2PSA": (Example((2,), channels=64, out_channels=64),),
    "C2f": (Example((2, True), out_channels=48),),
    "C2fCIB": (
        Example((2, True, True), out_channels=48),
        Example((1, True), kwargs={"cib_scales": ["s"], "scale": "n"}, out_channels=32),
    ),
    "C2fFaster": (Example((2,), out_channels=48),),
    "C3": (Example((2,), out_channels=48),),
    "C3k": (Example((2,), out_channels=48),),
    "C3k2": (Example((2, False, 0.25), out_channels=64), Example((1, True), out_channels=48)),
    "CIB": (Example((True, 0.5, True), out_channels=32), Example((False,), out_channels=48)),
    "CBAM": (Example((8,)),),
    "CSPLayer": (Example((2,), out_channels=48), Example((1, False, 0.5, True), out_channels=48)),
    "Concat": (Example((1,), channels=(16, 24)),),
    "Conv": (Example((3, 2), out_channels=48, scale=0.5),),
    "CoordAtt": (Example((8,)),),
    "DWConv": (Example((3,), out_channels=64),),
    "Detect": (
        Example(
            (3,), channels=(16, 24, 32), eval_shape=lambda b, a: (b, 4 + 3, a), raw_per_cell=67
        ),
        Example(
            (3, 16, "dwconv"),
            channels=(16, 24, 32),
            eval_shape=lambda b, a: (b, 4 + 3, a),
            raw_per_cell=67,
        ),
    ),
    "ECA": (Example(()), Example((5,), channels=48)),
    # Stochastic depth may drop every sample of a small batch (no gradient): seed-dependent, so
    # one example switches it off; C2fFaster keeps the default 0.1.
    "FasterBlock": (
        Example(kwargs={"drop_path": 0.0}, out_channels=32),
        Example(channels=16, out_channels=32),
    ),
    "Focus": (
        Example((3,), out_channels=48, scale=0.5),
        Example((1, 2), channels=3, out_channels=16, scale=0.25),
    ),
    "Identity": (Example(),),
    "PSA": (Example(channels=64, out_channels=64),),
    "Proto": (Example((16,), out_channels=8, scale=2.0),),
    "RepVGGDW": (Example(out_channels=32),),
    "SCDown": (Example((3, 2), out_channels=48, scale=0.5),),
    "SE": (Example((8,)),),
    "Segment": (
        Example(
            (3, 8, 16),
            channels=(16, 24, 32),
            eval_shape=lambda b, a: (b, 4 + 3, a),
            raw_per_cell=67,
            masks=(8, 8),
        ),
        Example(
            (2, 4, 8, True, 16, "dwconv"),
            channels=(16, 24, 32),
            eval_shape=lambda b, a: (b, 4 + 2, a),
            raw_per_cell=66,
            masks=(8, 4),
        ),
    ),
    "SPPF": (Example((5,), out_channels=48),),
    "Upsample": (Example((None, 2, "nearest"), scale=2.0),),
    "YOLOXHead": (
        Example(
            (3, 16), channels=(16, 24, 32), eval_shape=lambda b, a: (b, a, 5 + 3), raw_per_cell=8
        ),
        Example(
            (2, 24, True),
            channels=(16, 24, 32),
            eval_shape=lambda b, a: (b, a, 5 + 2),
            raw_per_cell=7,
        ),
    ),
    # v10Detect: max_det rows; 42 anchors here, so 128 rows hold every (anchor, class) pair
    # followed by zero rows, and 10 rows are a true top-k. Training: both branches per level.
    "v10Detect": (
        Example(
            (3, 10), channels=(16, 24, 32), eval_shape=lambda b, a: (b, 10, 6), raw_per_cell=134
        ),
        Example(
            (2, 128), channels=(16, 24, 32), eval_shape=lambda b, a: (b, 128, 6), raw_per_cell=132
        ),
    ),
}

#: Registered parts that map images to vectors, not feature maps to feature maps: the direction
#: model's parts (shapes, gradients and ONNX swept in tests/active/test_direction.py).
SWEPT_ELSEWHERE = ("fruitnet.active.",)


def swept_here(spec: registry.ModuleSpec) -> bool:
    return not spec.cls.__module__.startswith(SWEPT_ELSEWHERE)


CASES = [
    pytest.param(spec, example, id=f"{spec.name}-{i}")
    for spec in registry.specs()
    if swept_here(spec)
    for i, example in enumerate(EXAMPLES.get(spec.name, (Example(),)))
]


def build(spec: registry.ModuleSpec, ex: Example) -> nn.Module:
    """Construct a module the way the builder would for its role."""
    if spec.role == "block":
        return spec.cls(ex.channels, ex.out_channels, *ex.args, **ex.kwargs)
    if spec.role == "attention":
        return spec.cls(ex.channels, *ex.args, **ex.kwargs)
    if spec.role == "head":
        module = spec.cls(*ex.args, in_channels=list(ex.channels), **ex.kwargs)
        module.set_strides(list(HEAD_STRIDES))
        return module
    return spec.cls(*ex.args, **ex.kwargs)


def make_inputs(spec: registry.ModuleSpec, ex: Example, size: tuple[int, int, int]) -> list:
    """Forward inputs as a list of tensors; list-input roles get one tensor per entry."""
    batch, h, w = size
    if spec.role == "head":
        batch, h, w = HEAD_IMAGE_A if size == SIZE_A else HEAD_IMAGE_B
        return [torch.randn(batch, c, h // s, w // s) for c, s in zip(ex.channels, HEAD_STRIDES)]
    channels = ex.channels if isinstance(ex.channels, tuple) else (ex.channels,)
    return [torch.randn(batch, c, h, w) for c in channels]


def call(spec: registry.ModuleSpec, module: nn.Module, inputs: list) -> Any:
    return module(inputs) if spec.role in ("concat", "head") else module(inputs[0])


def split_mask_outputs(ex: Example, out: Any, inputs: list) -> tuple[Any, list[torch.Tensor]]:
    """A mask head's ``(main, coeffs, protos)`` → ``main`` and the checked mask tensors."""
    if ex.masks is None:
        return out, []
    assert isinstance(out, tuple) and len(out) == 3, "mask heads return (main, coeffs, protos)"
    main, coeffs, protos = out
    b, _, h, w = inputs[0].shape
    k, nm = ex.masks
    assert tuple(coeffs.shape) == (b, k, sum(x.shape[2] * x.shape[3] for x in inputs))
    assert tuple(protos.shape) == (b, nm, 2 * h, 2 * w)
    return main, [coeffs, protos]


def expected_shape(spec: registry.ModuleSpec, ex: Example, inputs: list) -> tuple[int, ...]:
    b, c, h, w = inputs[0].shape
    if spec.role == "head":
        return ex.eval_shape(b, sum(x.shape[2] * x.shape[3] for x in inputs))
    if spec.role == "concat":
        c = sum(x.shape[1] for x in inputs)
    elif spec.role == "block":
        c = ex.out_channels
    return (b, c, int(h * ex.scale), int(w * ex.scale))


def test_every_registered_module_has_an_example() -> None:
    missing = [
        name
        for name in registry.list_modules()
        if name not in EXAMPLES and swept_here(registry.get(name))
    ]
    assert not missing, f"add construction examples to EXAMPLES in {__file__} for: {missing}"


def test_sweep_covers_the_core_modules() -> None:
    names = set(registry.list_modules())
    expected = {"C2f", "C3k2", "SPPF", "C2PSA", "A2C2f", "C2fFaster", "SE", "CBAM", "Concat"}
    assert expected <= names


@pytest.mark.parametrize(("spec", "example"), CASES)
def test_output_shape(spec: registry.ModuleSpec, example: Example) -> None:
    torch.manual_seed(0)
    module = build(spec, example).eval()
    for size in (SIZE_A, SIZE_B):
        inputs = make_inputs(spec, example, size)
        with torch.no_grad():
            out, extra = split_mask_outputs(example, call(spec, module, inputs), inputs)
        assert isinstance(out, torch.Tensor), f"{spec.name}: eval forward must return one tensor"
        assert tuple(out.shape) == expected_shape(spec, example, inputs)
        assert all(torch.isfinite(t).all() for t in (out, *extra))


@pytest.mark.parametrize(("spec", "example"), CASES)
def test_every_parameter_gets_a_gradient(spec: registry.ModuleSpec, example: Example) -> None:
    torch.manual_seed(0)
    module = build(spec, example).train()
    inputs = [x.requires_grad_() for x in make_inputs(spec, example, SIZE_B)]
    out, extra = split_mask_outputs(example, call(spec, module, inputs), inputs)
    outs = out if isinstance(out, list | tuple) else [out]
    if spec.role == "head":
        assert len(outs) == len(inputs), "training forward returns one raw map per level"
        for raw, x in zip(outs, inputs):
            b, _, h, w = x.shape
            assert raw.shape[0] == b and raw.numel() == b * h * w * example.raw_per_cell
    outs = [*outs, *extra]
    # Random weights: a plain sum would give zero gradients to every conv feeding a BatchNorm.
    loss = sum((o * torch.randn_like(o)).sum() for o in outs)
    loss.backward()
    trainable = [(n, p) for n, p in module.named_parameters() if p.requires_grad]
    no_grad = [n for n, p in trainable if p.grad is None or not bool(p.grad.abs().sum() > 0)]
    assert not no_grad, f"{spec.name}: parameters without gradient: {no_grad}"
    assert all(torch.isfinite(p.grad).all() for _, p in trainable)
    assert all(x.grad is not None and bool(x.grad.abs().sum() > 0) for x in inputs)


class _ListInput(nn.Module):
    """Lets the ONNX exporter feed list-input modules (Concat, heads) one tensor per input."""

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.module = module

    def forward(self, *xs: torch.Tensor) -> Any:
        return self.module(list(xs))


@pytest.mark.export
@pytest.mark.parametrize(("spec", "example"), CASES)
def test_onnx_export_matches_torch(spec: registry.ModuleSpec, example: Example, tmp_path) -> None:
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    module = build(spec, example).eval()
    # The exporter restores the wrapper's mode afterwards, so the wrapper must be in eval too.
    wrapped = _ListInput(module).eval() if spec.role in ("concat", "head") else module
    export_inputs = make_inputs(spec, example, SIZE_A)
    names = [f"in{i}" for i in range(len(export_inputs))]
    outputs = ["out", "coeffs", "protos"] if example.masks else ["out"]
    path = tmp_path / f"{spec.name}.onnx"
    torch.onnx.export(
        wrapped,
        tuple(export_inputs),
        str(path),
        input_names=names,
        output_names=outputs,
        opset_version=17,
        dynamo=False,
        dynamic_axes={n: {0: "batch", 2: f"h{i}", 3: f"w{i}"} for i, n in enumerate(names)},
    )
    run_inputs = make_inputs(spec, example, SIZE_B)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {n: x.numpy() for n, x in zip(names, run_inputs)})
    with torch.no_grad():
        want = call(spec, module, run_inputs)
    want = list(want) if example.masks else [want]
    assert len(got) == len(want)
    for g, t in zip(got, want):
        assert g.shape == tuple(t.shape)
        # Decoded head boxes are in pixels (up to ~100): a relative term keeps float32 rounding out.
        np.testing.assert_allclose(g, t.numpy(), rtol=1e-4, atol=1e-4)
