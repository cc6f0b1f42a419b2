"""Precision switch (fp32 / bf16 autocast / CUDA fp16), fp32 box decode, predictor options."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

import fruitnet
from fruitnet import precision as precision_mod
from fruitnet.errors import ConfigError
from fruitnet.inference.predictor import Predictor
from fruitnet.precision import Precision, as_float, resolve_precision

pytestmark = pytest.mark.usefixtures("one_torch_thread")
CPU, CUDA = torch.device("cpu"), torch.device("cuda")


@pytest.mark.parametrize("native", [True, False])
def test_amp_true_means_bf16_only_on_a_cpu_with_native_bf16(monkeypatch, native):
    monkeypatch.setattr(precision_mod, "native_bf16", lambda: native)
    p = resolve_precision(True, CPU)
    assert p.name == ("bf16" if native else "fp32")
    assert bool(p.notice) is (not native)  # the fallback says why, in one line
    assert "\n" not in p.notice
    assert not p.needs_scaler
    forced = resolve_precision("bf16", CPU)
    assert forced.name == "bf16" and bool(forced.notice) is (not native)


def test_cuda_amp_is_fp16_with_a_scaler_and_bf16_without():
    assert resolve_precision(True, CUDA) == Precision("fp16", "cuda")
    assert resolve_precision(True, CUDA).needs_scaler
    assert not resolve_precision("bf16", CUDA).needs_scaler
    assert resolve_precision("false", CPU).name == "fp32"  # strings from a YAML / CLI
    assert resolve_precision(None, CUDA).name == "fp32"


@pytest.mark.parametrize("bad", ["fp8", "banana", 3])
def test_unknown_precision_is_refused(bad):
    with pytest.raises(ConfigError, match="amp"):
        resolve_precision(bad, CPU)


def test_fp16_on_a_cpu_is_refused():
    with pytest.raises(ConfigError, match="CUDA"):
        resolve_precision("fp16", CPU)


def test_native_bf16_reads_the_cpu_flags(monkeypatch):
    monkeypatch.setattr(precision_mod, "cpu_flags", lambda: frozenset({"avx2", "amx_bf16"}))
    assert precision_mod.native_bf16()
    monkeypatch.setattr(precision_mod, "cpu_flags", lambda: frozenset({"avx2", "avx512f"}))
    assert not precision_mod.native_bf16()


def test_autocast_runs_convolutions_in_bf16_and_fp32_is_a_no_op():
    conv = torch.nn.Conv2d(3, 4, 3)
    x = torch.rand(1, 3, 8, 8)
    with Precision("bf16", "cpu").autocast():
        assert conv(x).dtype == torch.bfloat16
    with Precision("fp32", "cpu").autocast():
        assert conv(x).dtype == torch.float32


def test_as_float_walks_head_outputs():
    out = as_float(([torch.zeros(2, dtype=torch.bfloat16)], torch.ones(1, dtype=torch.half),
                    torch.arange(3)))  # fmt: skip
    assert out[0][0].dtype == torch.float32 and out[1].dtype == torch.float32
    assert out[2].dtype == torch.int64  # integer tensors are left alone


@pytest.mark.parametrize("cfg", ["yolov8n.yaml", "yolov5n.yaml", "yolov8n-seg.yaml"])
def test_heads_decode_in_fp32_under_bf16_autocast(cfg):
    """The decode of a bf16 forward is fp32 and equals decoding the same raw maps in fp32;
    decoding in bf16 would be off by pixels."""
    model = fruitnet.build_model(cfg, nc=2).eval()
    head = model.head
    x = torch.rand(1, 3, 128, 128)
    with torch.no_grad(), Precision("bf16", "cpu").autocast():
        head.train()
        raw = model(x)  # train-mode outputs of a bf16 forward
        head.eval()
        decoded = head.decode_fp32(raw)
    ref = head.decode(as_float(raw))
    for got, want in zip(precision_mod.tensors_of(decoded), precision_mod.tensors_of(ref)):
        assert got.dtype == torch.float32
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-4)


def test_predictor_half_and_channels_last_match_fp32():
    model = fruitnet.build_model("yolov8n.yaml", nc=1).eval()
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (200, 300, 3), dtype=np.uint8)
    base = Predictor(copy.deepcopy(model).fuse(), 160, conf=0.0)
    half = Predictor(copy.deepcopy(model).fuse(), 160, conf=0.0, half=True)
    last = Predictor(copy.deepcopy(model).fuse(), 160, conf=0.0, channels_last=True)
    assert half.precision.name == "bf16" and base.precision.name == "fp32"
    x, _ = base.preprocess([img])
    ref = base.run_model(x)
    xl, _ = last.preprocess([img])
    assert xl.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(last.run_model(xl), ref, rtol=1e-4, atol=1e-3)
    got = half.run_model(x)
    assert got.dtype == torch.float32
    # bf16 activations: boxes within a few pixels at 160 px, scores within 0.02
    assert (got[:, :4] - ref[:, :4]).abs().max() < 4.0
    assert (got[:, 4:] - ref[:, 4:]).abs().max() < 0.02
    det = half.predict(img)  # end to end: boxes in original pixels, fp32
    assert det.boxes.dtype == np.float32 and len(det) > 0
    assert det.boxes[:, 2].max() <= 300 + 1e-3
