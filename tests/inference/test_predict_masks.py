"""Predictor with a mask head: masks at the original size, from the kept anchors, drawn and
written as RLE by ``fruitnet predict``."""

from __future__ import annotations

import copy
import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from pycocotools import mask as mask_utils

from fruitnet.data.letterbox import scale_boxes
from fruitnet.inference.predictor import Predictor, load
from fruitnet.inference.sources import annotate
from fruitnet.models.checkpoint import save_checkpoint
from fruitnet.ops.boxes import amodal_region
from fruitnet.ops.masks import process_masks
from fruitnet.ops.nms import non_max_suppression
from fruitnet.structures.detections import Detections

pytestmark = pytest.mark.usefixtures("one_torch_thread")

_spec = importlib.util.spec_from_file_location(
    "seg_models", Path(__file__).with_name("seg_models.py")
)
seg_models = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(seg_models)

CONF, IOU, MAX_DET = 0.01, 0.5, 12


@pytest.fixture(scope="module")
def amodal_model(tmp_path_factory):
    return seg_models.fitted_seg_model(amodal=True, tmp_dir=tmp_path_factory.mktemp("cfg"))


@pytest.fixture(scope="module")
def predictor(amodal_model) -> Predictor:
    model = copy.deepcopy(amodal_model).fuse()
    return Predictor(model, seg_models.IMGSZ, conf=CONF, iou=IOU, max_det=MAX_DET)


def _inside(box, shape) -> np.ndarray:
    x1, y1, x2, y2 = np.ceil(np.asarray(box)).astype(int).clip(0)
    inside = np.zeros(shape, bool)
    inside[y1:y2, x1:x2] = True
    return inside


def test_masks_at_the_original_size_and_inside_the_boxes(predictor):
    img = seg_models.scene(72, 120)[0]
    det = predictor.predict(img)
    assert predictor.mask_count == 2 and len(det) > 3
    assert det.masks.shape == det.amodal_masks.shape == (len(det), 72, 120)
    assert det.masks.dtype == bool and det.amodal_masks.dtype == bool
    area = det.masks.sum((1, 2))
    assert (area > 0).all() and (area < det.masks[0].size).all()
    assert (det.masks != det.amodal_masks).any()  # the amodal coefficients are their own
    # amodal masks: inside the window around the (network-space, unclipped) box where the
    # hidden part may lie, mapped to the original image as the assembly maps it
    x, (ratio_pad,) = predictor.preprocess([np.ascontiguousarray(img[:, :, ::-1])])
    with torch.no_grad():
        rows = predictor.postprocess(predictor.model(x))[0]
    windows = scale_boxes(amodal_region(rows[:, :4].double()), (72, 120), ratio_pad=ratio_pad)
    assert len(windows) == len(det)
    beyond = 0
    for box, window, mask, amodal in zip(det.boxes, windows, det.masks, det.amodal_masks):
        assert not (mask & ~_inside(box, mask.shape)).any()  # visible: inside the box
        assert not (amodal & ~_inside(window.numpy(), mask.shape)).any()
        beyond += int((amodal & ~_inside(box, mask.shape)).sum())
    assert beyond > 0  # and not cropped to the visible box


def test_padded_copy_gives_the_same_masks_shifted(predictor):
    img = seg_models.scene(60, 96)[0]  # letterboxed to 96x96 by 18 px above and below
    padded = cv2.copyMakeBorder(img, 18, 18, 0, 0, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    a, b = predictor.predict(img), predictor.predict(padded)
    assert len(a) > 0 and len(a) == len(b)
    np.testing.assert_array_equal(a.scores, b.scores)
    assert b.masks.shape[1:] == (96, 96) and a.masks.shape[1:] == (60, 96)
    np.testing.assert_array_equal(b.masks[:, 18:78], a.masks)
    np.testing.assert_array_equal(b.amodal_masks[:, 18:78], a.amodal_masks)


def test_masks_come_from_the_kept_anchors(predictor, amodal_model):
    img = seg_models.scene(72, 120)[0]
    det = predictor.predict(img)
    x, (ratio_pad,) = predictor.preprocess([np.ascontiguousarray(img[:, :, ::-1])])
    with torch.no_grad():
        decoded, coeffs, protos = amodal_model(x)
    boxes, scores = amodal_model.head.split_decoded((decoded,))
    rows, anchors = non_max_suppression(boxes, scores, CONF, IOU, MAX_DET, return_indices=True)
    rows, chosen = rows[0], coeffs[0].T[anchors[0]]  # [n, 64]
    assert len(rows) == len(det)
    args = (predictor.input_hw, (72, 120), ratio_pad)
    nm = amodal_model.head.nm
    want_visible = process_masks(protos[0], chosen[:, :nm], rows[:, :4], *args)
    window = amodal_region(rows[:, :4])  # amodal masks: cropped to the window, not the box
    want_amodal = process_masks(protos[0], chosen[:, nm:], window, *args)
    ious = [seg_models.mask_iou(a, b) for a, b in zip(det.masks, want_visible)]
    ious += [seg_models.mask_iou(a, b) for a, b in zip(det.amodal_masks, want_amodal)]
    assert min(ious) > 0.999, ious  # the fused model: float rounding only


def test_predict_cli_draws_masks_and_writes_rle(amodal_model, load_tool, tmp_path):
    weights = tmp_path / "seg.pt"
    state = {k: v.clone() for k, v in amodal_model.state_dict().items()}
    save_checkpoint(weights, {"model_yaml": amodal_model.config(), "state_dict": state,
                              "names": amodal_model.names, "imgsz": seg_models.IMGSZ,
                              "ema": None})  # fmt: skip
    img = seg_models.scene(72, 120)[0]
    cv2.imwrite(str(tmp_path / "orchard.png"), img)
    out = tmp_path / "out"
    code = load_tool("predict").main(["--weights", str(weights), "--source",
                                      str(tmp_path / "orchard.png"), "--conf", str(CONF),
                                      "--iou", str(IOU), "--out", str(out)])  # fmt: skip
    assert code == 0
    records = json.loads((out / "predictions.json").read_text())["images"][0]["detections"]
    det = load(weights, conf=CONF, iou=IOU).predict(img)
    assert len(records) == len(det) > 0
    for rec, mask, amodal in zip(records, det.masks, det.amodal_masks):
        for key, want in (("mask", mask), ("amodal_mask", amodal)):
            rle = {"size": rec[key]["size"], "counts": rec[key]["counts"].encode()}
            np.testing.assert_array_equal(mask_utils.decode(rle).astype(bool), want)
    drawn = cv2.imread(str(out / "orchard.jpg")).astype(int)
    boxes_only = Detections(det.boxes, det.scores, det.classes, det.names,
                            image_shape=det.image_shape)  # fmt: skip
    with_masks = np.abs(drawn - annotate(img, det)).mean()  # JPEG error only
    assert with_masks < 0.5 * np.abs(drawn - annotate(img, boxes_only)).mean()


def test_annotate_fills_the_visible_mask_and_nothing_else(predictor):
    img = seg_models.scene(72, 120)[0]
    top = predictor.predict(img).select([0])
    boxes_only = Detections(top.boxes, top.scores, top.classes, top.names,
                            image_shape=top.image_shape)  # fmt: skip
    changed = (annotate(img, top) != annotate(img, boxes_only)).any(-1)
    kernel = np.ones((5, 5), np.uint8)
    near = cv2.dilate((top.masks[0] | top.amodal_masks[0]).astype(np.uint8), kernel) > 0
    assert not changed[~near].any()  # only masks and their outlines are added
    core = cv2.erode(top.masks[0].astype(np.uint8), kernel) > 0
    assert core.sum() > 20 and changed[core].mean() > 0.8
