"""HarvestPipeline on a drawn tomato with a fake detector; analyze() and tools/analyze.py."""

import json

import cv2
import numpy as np
import pytest

from fruitnet.harvest.analyze import analyze
from fruitnet.harvest.pipeline import HarvestPipeline
from fruitnet.harvest.transforms import HandEye, rigid_transform
from fruitnet.structures.detections import Detections

from .scenes import make_scene

NAMES = {0: "tomato_ripe", 1: "calyx"}


def tomato(dx: float = 0.0):
    s = make_scene(radius=45.0, center=(160.3 + dx, 120.6))
    cx, cy = s.center
    cv2.circle(s.image, (int(round(cx)), int(round(cy - 25))), 6, (40, 90, 30), -1)
    return s


class FakeDetector:
    """Returns the scene's fruit box, a calyx box and a far-away second calyx."""

    def __init__(self, scene, jitter=0.0):
        self.scene, self.jitter, self.calls = scene, jitter, 0

    def predict(self, image):
        self.calls += 1
        cx, cy = self.scene.center
        j = self.jitter * np.sin(self.calls)
        boxes = [np.add(self.scene.box, j), [cx - 6 + 0.5, cy - 31 + 0.5, cx + 6.5, cy - 18.5]]
        return Detections(boxes, [0.9, 0.7], [0, 1], NAMES, None, image.shape[:2])


def test_one_record_per_fruit_with_everything(tmp_path):
    s = tomato()
    t = rigid_transform(np.eye(3), [0.0, 0.0, 1000.0])
    pipe = HarvestPipeline(
        FakeDetector(s), s.camera, hand_eye=HandEye("eye_to_hand", cam_to_base=t)
    )
    (rec,) = pipe(s.image, s.depth)
    assert rec.class_name == "tomato_ripe" and rec.calyx_box is not None
    assert abs(rec.diameter_px - 90) < 1.5 and abs(rec.diameter_mm - 80) < 1.6
    true_center = s.camera.pixel_to_camera(np.array(s.center), s.depth_center_mm)
    np.testing.assert_allclose(rec.center_cam_mm, true_center, atol=4.0)
    np.testing.assert_allclose(rec.center_base_mm, np.add(rec.center_cam_mm, [0, 0, 1000]))
    assert rec.pose_angle_deg == pytest.approx(90, abs=3)
    assert len(rec.grasp_px) == 2 and len(rec.grasp_base_mm) == 2
    assert rec.occlusion is not None and rec.occlusion < 0.1
    assert rec.ripeness == 1.0 and rec.ripe_red_rule
    assert rec.decision == "harvest"
    json.dumps(rec.to_dict())  # plain JSON


def test_callable_detector_steps_and_errors():
    s = tomato()
    det = FakeDetector(s)
    pipe = HarvestPipeline(det.predict, steps=["diameter", "decision"])
    (rec,) = pipe(s.image)
    assert rec.diameter_px is not None and rec.occlusion is None and rec.diameter_mm is None
    assert rec.pose_angle_deg is None and rec.decision == "harvest"
    with pytest.raises(ValueError, match="unknown steps"):
        HarvestPipeline(det, steps=["diameter", "teleport"])
    with pytest.raises(TypeError, match="Detections"):
        HarvestPipeline(lambda im: [])(s.image)
    with pytest.raises(ValueError, match="depth shape"):
        HarvestPipeline(det)(s.image, s.depth[:5])


def test_missing_camera_and_depth_are_notes_not_numbers():
    s = tomato()
    (rec,) = HarvestPipeline(FakeDetector(s))(s.image, s.depth)
    assert rec.center_cam_mm is None and rec.diameter_mm is None
    assert any("intrinsics" in n for n in rec.notes)
    (rec,) = HarvestPipeline(FakeDetector(s), s.camera)(s.image, np.zeros_like(s.depth))
    assert rec.center_cam_mm is None and any("no valid depth" in n for n in rec.notes)


def test_tracking_averages_the_last_n_frames():
    s = tomato()
    pipe = HarvestPipeline(
        FakeDetector(s, jitter=1.5), s.camera, track=True, window=4, steps=["diameter", "position"]
    )
    history = []
    for _ in range(6):
        (rec,) = pipe(s.image, s.depth)
        history.append(rec.center_cam_mm)
        assert rec.track_id == 0
    np.testing.assert_allclose(rec.center_cam_mm_avg, np.mean(history[-4:], axis=0), atol=1e-9)
    assert rec.diameter_mm_avg is not None


def test_analyze_writes_json_and_preview(tmp_path):
    s = tomato()
    src = tmp_path / "img"
    src.mkdir()
    cv2.imwrite(str(src / "a.png"), cv2.cvtColor(s.image, cv2.COLOR_RGB2BGR))
    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "depth" / "a.png"), s.depth)
    (tmp_path / "camera.json").write_text(json.dumps(s.camera.to_dict()))
    out = tmp_path / "out"
    results = analyze(FakeDetector(s), src, tmp_path / "depth", tmp_path / "camera.json", out)
    (recs,) = results.values()
    assert len(recs) == 1 and recs[0].diameter_mm is not None
    data = json.loads((out / "a.json").read_text())
    assert data["fruits"][0]["class_name"] == "tomato_ripe" and data["depth"].endswith("a.png")
    assert cv2.imread(str(out / "a_harvest.jpg")).shape == s.image.shape


@pytest.mark.parametrize("flag", ["--weights", "--source", "--camera", "--depth"])
def test_tool_missing_files_exit_2_with_one_line(tmp_path, capsys, flag, load_tool):
    tool = load_tool("analyze")
    img = tmp_path / "x.png"
    cv2.imwrite(str(img), np.zeros((8, 8, 3), np.uint8))
    weights = tmp_path / "w.pt"
    weights.write_text("")
    args = {"--weights": str(weights), "--source": str(img)}
    args[flag] = str(tmp_path / "missing.file")
    argv = [v for kv in args.items() for v in kv]
    assert tool.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not found" in err and flag in err


def test_detectors_with_a_bgr_flag_are_told_the_frame_is_rgb():
    s = tomato()
    seen = {}

    class BgrDefault(FakeDetector):
        def predict(self, image, bgr=True):
            seen["bgr"] = bgr
            return super().predict(image)

    HarvestPipeline(BgrDefault(s), steps=["decision"])(s.image)
    assert seen["bgr"] is False


class TwoFruits:
    """A sure, unoccluded fruit (harvest) and an unsure one (explore)."""

    def predict(self, image):
        boxes = [[20.0, 20.0, 80.0, 80.0], [150.0, 60.0, 210.0, 130.0]]
        return Detections(boxes, [0.9, 0.4], [0, 0], NAMES, None, image.shape[:2])


def test_exploring_fruits_get_the_direction_models_moves(tmp_path):
    from fruitnet.active.direction import (
        DirectionPredictor,
        build_direction_model,
        save_direction_checkpoint,
    )

    head = [[-1, 1, "GlobalAvgPool", []], [-1, 1, "DirectionHead", {"hidden": [16]}]]
    model = build_direction_model({"imgsz": 64, "backbone": [[-1, 1, "Conv", [8, 3, 2]]],
                                   "head": head})  # fmt: skip
    predictor = DirectionPredictor(model)
    s = tomato()
    plain = HarvestPipeline(TwoFruits(), steps=["decision"])(s.image)
    sure, unsure = HarvestPipeline(TwoFruits(), steps=["decision"], direction=predictor)(s.image)
    assert [r.decision for r in (sure, unsure)] == ["harvest", "explore"]
    assert sure.direction_mm is None and all(r.direction_mm is None for r in plain)
    want = predictor.predict(s.image, unsure.box)  # the crop around the unsure fruit's box
    np.testing.assert_allclose(unsure.direction_mm, want, rtol=1e-6, atol=1e-6)
    assert np.shape(unsure.direction_mm) == (3, 3)
    whole = predictor.predict(s.image, None)
    assert not np.allclose(want, whole)  # per fruit, not per frame
    json.dumps(unsure.to_dict())
    weights = save_direction_checkpoint(tmp_path / "best.pt", model)
    (_, again) = HarvestPipeline(TwoFruits(), steps=["decision"], direction=weights)(s.image)
    np.testing.assert_allclose(again.direction_mm, want, rtol=1e-5, atol=1e-5)
    with pytest.raises(TypeError, match="direction must be a DirectionPredictor"):
        HarvestPipeline(TwoFruits(), direction=3)
