"""The head interface: every registered head implements it, and its callers need nothing else."""

from __future__ import annotations

import pytest
import torch

import fruitnet
from fruitnet import registry
from fruitnet.errors import ModelConfigError
from fruitnet.heads import AnchorDetect, Detect, Head
from fruitnet.heads.dfl import ExportDFL


def test_every_registered_head_implements_the_interface():
    fruitnet.list_modules()  # registers the built-ins
    heads = [registry.get(name).cls for name in registry.list_modules(role="head")]
    assert {Detect, AnchorDetect} <= set(heads)
    for cls in heads:
        assert issubclass(cls, Head) and not getattr(cls, "__abstractmethods__", None)
        assert Head.for_output_format(cls.output_format) is cls
        assert cls.loss_names and cls.quant_branches and cls.anchor_axis in (1, 2)


def test_split_decoded_gives_xyxy_boxes_and_class_scores():
    # Detect: [B, 4 + nc, A] with (cx, cy, w, h) first
    pred = torch.tensor([[[10.0, 50.0], [20.0, 60.0], [4.0, 10.0], [6.0, 20.0],
                          [0.9, 0.1], [0.2, 0.8]]])  # fmt: skip
    boxes, scores = Detect.split_decoded(pred)
    assert boxes.tolist() == [[[8.0, 17.0, 12.0, 23.0], [45.0, 50.0, 55.0, 70.0]]]
    torch.testing.assert_close(scores, torch.tensor([[[0.9, 0.2], [0.1, 0.8]]]))
    # AnchorDetect: [B, A, 5 + nc], score = objectness × class probability
    pred = torch.tensor([[[10.0, 20.0, 4.0, 6.0, 0.5, 0.8, 0.4]]])
    boxes, scores = AnchorDetect.split_decoded(pred)
    assert boxes.tolist() == [[[8.0, 17.0, 12.0, 23.0]]]
    torch.testing.assert_close(scores, torch.tensor([[[0.4, 0.2]]]))


def test_unknown_layouts_duplicate_layouts_and_missing_methods_are_refused():
    with pytest.raises(ValueError, match="unknown head output format 'xyxy'; known: xywh_cls"):
        Head.for_output_format("xyxy")
    with pytest.raises(TypeError, match="already Detect's"):
        type("Copy", (Head,), {"output_format": "xywh_cls"})
    incomplete = type("Incomplete", (Head,), {"output_format": "incomplete_layout"})
    with pytest.raises(TypeError, match="abstract"):
        incomplete()


def test_a_graph_must_end_in_a_head():
    cfg = {"nc": 1, "backbone": [[-1, 1, "Conv", [16, 3, 2]]], "head": [[-1, 1, "Conv", [8]]]}
    with pytest.raises(ModelConfigError, match="last layer must be a detection head.*got Conv"):
        fruitnet.build_model(cfg)


def test_export_hook_swaps_the_dfl_for_the_last_axis_softmax():
    head = Detect(2, in_channels=[16, 32, 64]).eval()
    head.set_strides([8, 16, 32])
    x = [torch.randn(1, c, 64 // s, 64 // s) for c, s in ((16, 8), (32, 16), (64, 32))]
    with torch.no_grad():
        before = head(x)
        head.prepare_export()
        after = head(x)
    assert isinstance(head.dfl, ExportDFL)
    torch.testing.assert_close(before, after, atol=1e-5, rtol=1e-5)
