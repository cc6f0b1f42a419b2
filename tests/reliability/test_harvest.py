"""Harvest outputs under bad input: no NaN or inf a robot would act on.

Every public harvest function (``fruitnet.harvest.__all__``) is fed NaN, ±inf, huge, zero and
negative numbers. What comes back must be finite, or a result marked invalid with a reason, or a
``ValueError`` naming the bad argument; never a valid result holding NaN/inf and never an
unrelated exception (``cv2.error``, ``ZeroDivisionError``, ``IndexError``, ...).

The property tests use hypothesis when it is installed and a fixed grid of bad values otherwise
(see :func:`corrupted`). Images are small (96 x 128) so the whole file runs in seconds.
"""

from __future__ import annotations

import dataclasses
import enum
import inspect
import math
import numbers
import re

import cv2
import numpy as np
import pytest

from fruitnet.harvest import (
    Action,
    DiameterParams,
    HandEye,
    HarvestPipeline,
    Intrinsics,
    IoUTracker,
    MovingAverage,
    OcclusionParams,
    PerceptionParams,
    RipenessParams,
    apply_transform,
    box_centre_depth,
    calibrate_occlusion,
    calyx_pose,
    class_ripeness,
    colour_ripeness,
    decide,
    estimate_diameter,
    fit_occlusion_calibrator,
    invert_transform,
    match_calyces,
    occlusion_rate,
    rigid_transform,
    robust_depth,
)
from fruitnet.harvest.draw import draw_records
from fruitnet.harvest.edges import EdgeParams
from fruitnet.structures.detections import Detections

try:
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st
except ImportError:  # the property tests fall back to a fixed grid of bad values
    st = None

# huge inputs overflow on purpose: numpy's overflow warnings are expected here
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

NAN, INF = math.nan, math.inf
NASTY = (NAN, INF, -INF, 1e300, -1e300, 1e308, -1e308, 0.0, -1.0, 1e-300)

# --------------------------------------------------------------------------------------------
# a small scene: a red sphere with a dark calyx on leaf green, sphere depth in mm

H, W, F = 96, 128, 300.0
CENTER, RADIUS, DIAMETER_MM = (63.3, 47.6), 30.0, 80.0
Z_CENTER = F * DIAMETER_MM / 2 / RADIUS  # 400 mm
NAMES = {0: "tomato_ripe", 1: "calyx"}


def _scene():
    rng = np.random.default_rng(0)
    img = np.empty((H, W, 3))
    img[:] = (45, 110, 40)
    img += rng.normal(0, 5, img.shape)
    yy, xx = np.mgrid[:H, :W]
    rho2 = ((xx - CENTER[0]) ** 2 + (yy - CENTER[1]) ** 2) / RADIUS**2
    fruit = rho2 <= 1
    img[fruit] = (200, 35, 30)
    img = np.clip(img, 0, 255).astype(np.uint8)
    cv2.circle(img, (63, 30), 4, (40, 90, 30), -1)  # the calyx, above the centre
    depth = np.full((H, W), 1500.0)
    depth[fruit] = Z_CENTER - DIAMETER_MM / 2 * np.sqrt(1 - rho2[fruit])
    return img, depth, fruit


IMAGE, DEPTH, MASK = _scene()
CAMERA = Intrinsics(F, F, (W - 1) / 2, (H - 1) / 2, W, H)
FRUIT_BOX = (
    CENTER[0] - RADIUS + 0.5,
    CENTER[1] - RADIUS + 0.5,
    CENTER[0] + RADIUS + 0.5,
    CENTER[1] + RADIUS + 0.5,
)
CALYX_BOX = (59.5, 26.5, 68.5, 35.5)
CIRCLE = (*CENTER, RADIUS)


def as_kind(image: np.ndarray, kind: str) -> np.ndarray:
    """The uint8 ``image`` as another dtype holding the same picture."""
    if kind == "uint16":
        return image.astype(np.uint16) * 257
    if kind == "float01":
        return (image / 255.0).astype(np.float32)
    if kind == "float255":
        return image.astype(np.float64)
    return image.copy()


def with_pixel(image: np.ndarray, value: float) -> np.ndarray:
    """A float ``image`` with one pixel on the fruit's edge set to ``value``."""
    out = image.copy()
    if out.dtype.kind == "f":
        out[int(CENTER[1]), int(CENTER[0] + RADIUS), 0] = value
    return out


def with_depth(value: float) -> np.ndarray:
    """The scene depth with the fruit's central patch set to ``value``."""
    out = DEPTH.copy()
    cx, cy = int(CENTER[0]), int(CENTER[1])
    out[cy - 8 : cy + 8, cx - 8 : cx + 8] = value
    return out


# --------------------------------------------------------------------------------------------
# what "safe" means


def leaves(value, path: str = "result"):
    """``(path, number)`` for every number inside a result (dataclasses, dicts, sequences)."""
    if value is None or isinstance(value, (str, bytes, bool, enum.Enum)):
        return
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            yield from leaves(getattr(value, f.name), f"{path}.{f.name}")
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from leaves(v, f"{path}[{k!r}]")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from leaves(v, f"{path}[{i}]")
    elif isinstance(value, np.ndarray):
        if value.dtype.kind in "biufc":
            for i, v in enumerate(value.reshape(-1).tolist()):
                yield from leaves(v, f"{path}[{i}]")
    elif isinstance(value, (numbers.Number, np.generic)):
        yield path, value


def assert_safe(result) -> None:
    """A valid result (or one without a ``valid`` flag) holds only finite numbers; an invalid
    one says why. A list of results is checked result by result."""
    if isinstance(result, list) and result and dataclasses.is_dataclass(result[0]):
        for r in result:
            assert_safe(r)
        return
    if getattr(result, "valid", True) is False:
        assert str(getattr(result, "reason", "")).strip(), f"invalid without a reason: {result}"
        return
    bad = [(p, v) for p, v in leaves(result) if not math.isfinite(v)]
    assert not bad, f"non-finite numbers in a valid result: {bad}"


def call(fn, *args, expect: tuple[str, ...] = (), **kwargs):
    """``fn(*args, **kwargs)``: a result must be safe; a ValueError must name one of ``expect``.

    Returns the result, or ``None`` when a (clear) ValueError was raised.
    """
    try:
        result = fn(*args, **kwargs)
    except ValueError as err:
        names = "|".join(re.escape(n) for n in expect)
        assert expect and re.search(rf"\b({names})\b", str(err)), (
            f"{getattr(fn, '__name__', fn)} raised a ValueError that names none of {expect}: {err}"
        )
        return None
    assert_safe(result)
    return result


def camera_from(k) -> Intrinsics:
    """``Intrinsics(*k)`` if it accepts ``k`` (else the ValueError must name the field), or the
    scene camera, so the call under test still runs."""
    cam = call(lambda: Intrinsics(*k, W, H), expect=("fx", "fy", "cx", "cy"))
    return CAMERA if cam is None else cam


def corrupted(*bases: tuple[float, ...], max_examples: int = 50):
    """Run a test on copies of ``bases`` (tuples of valid numbers, one per trailing argument of
    the test) with entries swapped for bad values.

    With hypothesis, it swaps up to three entries per base, each for a value of ``NASTY`` or any
    float (NaN and inf included); without it, every entry of every base takes every value of
    ``NASTY`` in turn, the other entries keeping their valid values.
    """

    def deco(test):
        names = list(inspect.signature(test).parameters)[-len(bases) :]
        if st is not None:
            strategies = {name: _swapped(base) for name, base in zip(names, bases)}
            return settings(
                max_examples=max_examples,
                deadline=None,
                database=None,
                phases=(Phase.explicit, Phase.generate, Phase.shrink),  # no slow 'explain'
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
            )(given(**strategies)(test))
        cases = []
        for i, base in enumerate(bases):
            for j in range(len(base)):
                for v in NASTY:
                    case = [tuple(b) for b in bases]
                    case[i] = base[:j] + (v,) + base[j + 1 :]
                    cases.append(case[0] if len(bases) == 1 else tuple(case))
        return pytest.mark.parametrize(",".join(names), cases)(test)

    return deco


def _swapped(base: tuple[float, ...]):
    """Strategy: ``base`` with up to three entries swapped for bad values."""
    bad = st.one_of(st.sampled_from(NASTY), st.floats())
    swaps = st.lists(st.tuples(st.integers(0, len(base) - 1), bad), max_size=3)

    def apply(pairs):
        out = list(base)
        for i, v in pairs:
            out[i] = v
        return tuple(out)

    return swaps.map(apply)


def split(values, *sizes):
    out, i = [], 0
    for n in sizes:
        out.append(tuple(values[i : i + n]))
        i += n
    return out


# ============================================================================================
# 3. regression tests: valid results holding NaN/inf, unchecked inputs


@pytest.mark.parametrize("center", [(NAN, NAN), (INF, 40.0), (60.0, -INF)])
def test_calyx_pose_with_a_non_finite_fruit_centre_is_invalid(center):
    pose = calyx_pose(FRUIT_BOX, CALYX_BOX, fruit_center=center)
    assert not pose.valid and "fruit_center" in pose.reason
    assert pose.grasp_px is None and pose.vector_px is None and pose.angle_deg is None


@pytest.mark.parametrize("z", [NAN, INF, -300.0, 0.0])
def test_calyx_pose_with_a_bad_fruit_depth_has_no_3d_outputs(z):
    pose = calyx_pose(FRUIT_BOX, CALYX_BOX, None, DEPTH, CAMERA, fruit_depth_mm=z)
    assert pose.valid and pose.grasp_px is not None  # the 2-D pose does not need depth
    assert pose.grasp_cam_mm is None and pose.vector_cam_mm is None
    assert "fruit_depth_mm" in pose.reason


def test_calyx_pose_good_input_is_unchanged():
    pose = calyx_pose(FRUIT_BOX, CALYX_BOX, None, DEPTH, CAMERA, np.eye(4))
    assert pose.valid and pose.angle_deg == pytest.approx(90, abs=2)
    assert np.isfinite(pose.grasp_base_mm).all() and np.isfinite(pose.vector_base_mm).all()
    assert np.linalg.norm(np.subtract(*pose.grasp_cam_mm)) == pytest.approx(DIAMETER_MM, rel=0.03)


@pytest.mark.parametrize("bad", [NAN, INF])
def test_calyx_pose_refuses_a_non_finite_cam_to_base(bad):
    t = np.eye(4)
    t[0, 3] = bad
    with pytest.raises(ValueError, match="cam_to_base"):
        calyx_pose(FRUIT_BOX, CALYX_BOX, None, DEPTH, CAMERA, t)


@pytest.mark.parametrize("field", ["fx", "fy", "cx", "cy"])
@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_intrinsics_refuse_non_finite_values(field, bad):
    values = {"fx": 300.0, "fy": 300.0, "cx": 63.5, "cy": 47.5} | {field: bad}
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        Intrinsics(**values)


@pytest.mark.parametrize("field", ["width", "height"])
@pytest.mark.parametrize("bad", [NAN, INF, -1, 2.5])
def test_intrinsics_refuse_bad_image_sizes(field, bad):
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        Intrinsics(300, 300, 63.5, 47.5, **{field: bad})


def test_intrinsics_refuse_non_finite_distortion_and_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="dist"):
        Intrinsics(300, 300, 63.5, 47.5, dist=[0.1, NAN, 0, 0, 0])
    path = tmp_path / "camera.yaml"
    path.write_text("fx: 300\nfy: 300\ncx: .inf\ncy: 47.5\n")
    with pytest.raises(ValueError, match=r"camera\.yaml.*\bcx\b"):
        Intrinsics.from_file(path)


def test_hand_eye_refuses_non_finite_transforms():
    bad = np.eye(4)
    bad[1, 3] = NAN
    with pytest.raises(ValueError, match="cam_to_ee"):
        HandEye("eye_in_hand", cam_to_ee=bad)
    with pytest.raises(ValueError, match="cam_to_base"):
        HandEye("eye_to_hand", cam_to_base=np.where(np.eye(4) > 0, INF, 0.0))
    with pytest.raises(ValueError, match="ee_pose"):
        HandEye("eye_in_hand", cam_to_ee=np.eye(4)).camera_to_base(bad)


def test_transforms_refuse_non_finite_values():
    with pytest.raises(ValueError, match="translation"):
        rigid_transform(np.eye(3), [0.0, NAN, 0.0])
    with pytest.raises(ValueError, match="rotation"):
        rigid_transform(np.full((3, 3), NAN))
    with pytest.raises(ValueError, match="transform"):
        apply_transform(np.full((4, 4), INF), np.zeros(3))
    with pytest.raises(ValueError, match="points"):
        apply_transform(np.eye(4), [1.0, NAN, 2.0])
    with pytest.raises(ValueError, match="transform"):
        invert_transform(np.full((4, 4), NAN))
    # finite input whose result overflows is refused too
    with pytest.raises(ValueError, match="overflow"):
        apply_transform(rigid_transform(translation=[1e308, 0, 0]), [1e308, 0, 0])


@pytest.mark.parametrize("confidence", [NAN, INF, 1e300, -0.5])
def test_decide_refuses_a_bad_confidence(confidence):
    for exploring in (False, True):
        with pytest.raises(ValueError, match="confidence"):
            decide(confidence, 0.1, exploring)


@pytest.mark.parametrize("occlusion", [NAN, -INF, 1.5])
def test_decide_refuses_a_bad_occlusion(occlusion):
    with pytest.raises(ValueError, match="occlusion"):
        decide(0.9, occlusion)


def test_box_depths_are_finite_or_none():
    huge = np.full((H, W), 1e308)
    assert robust_depth(huge, FRUIT_BOX) is None  # the median overflows
    assert box_centre_depth(huge, FRUIT_BOX, F) is None
    assert robust_depth(DEPTH, FRUIT_BOX, central=0.5, min_valid=0) is not None
    assert robust_depth(np.zeros((H, W)), FRUIT_BOX, min_valid=0) is None  # no pixel at all
    assert robust_depth(DEPTH, [-1e308, -1e308, 1e308, 1e308]) is not None  # clipped
    for focal in (0.0, -5.0, NAN, INF):
        with pytest.raises(ValueError, match="focal"):
            box_centre_depth(DEPTH, FRUIT_BOX, focal)
    for central in (0.0, NAN, INF):
        with pytest.raises(ValueError, match="central"):
            robust_depth(DEPTH, FRUIT_BOX, central=central)


def test_match_calyces_skips_non_finite_boxes():
    fruits = [[NAN, 0, 10, 10], FRUIT_BOX, [1e308, 1e308, 1e308, 1e308]]
    calyces = [CALYX_BOX, [0, 0, INF, 5]]
    assert match_calyces(fruits, calyces) == [(1, 0)]
    assert match_calyces(fruits, calyces, max_gap=INF) == [(1, 0)]


def test_estimate_diameter_huge_box_and_depth():
    res = estimate_diameter(IMAGE, [-1e308, -1e308, 1e308, 1e308])
    assert not res.valid and res.reason
    res = estimate_diameter(IMAGE, FRUIT_BOX, np.full((H, W), 1e308), CAMERA)
    assert res.valid and res.diameter_mm is None and res.depth_mm is None and res.mm_reason
    good = estimate_diameter(IMAGE, FRUIT_BOX, DEPTH, CAMERA)
    assert good.diameter_mm == pytest.approx(DIAMETER_MM, rel=0.03)
    # a focal length shorter than the fruit's radius makes the sphere model meaningless
    tiny = Intrinsics(1e-3, 1e-3, (W - 1) / 2, (H - 1) / 2)
    res = estimate_diameter(IMAGE, FRUIT_BOX, DEPTH, tiny)
    assert res.diameter_mm is None or res.diameter_mm > 0
    assert_safe(res)


def test_calibrate_occlusion_refuses_bad_samples_and_steps():
    good = [(0.1, 0.2, 0.15), (0.5, 0.4, 0.45), (0.3, 0.3, 0.3)]
    cal = calibrate_occlusion(good)
    assert np.isfinite(cal.rmse) and sum(cal.weights) == pytest.approx(1)
    for bad in [(NAN, 0.2, 0.1), (0.1, INF, 0.1), (0.1, 0.2, 1e300), (-1.5, 0.2, 0.1)]:
        with pytest.raises(ValueError, match="sample 3"):
            calibrate_occlusion(good + [bad])
    for step in (0.0, -0.1, NAN, INF, 0.9):
        with pytest.raises(ValueError, match="step"):
            calibrate_occlusion(good, step=step)


def test_tracker_refuses_non_finite_boxes():
    tracker = IoUTracker()
    with pytest.raises(ValueError, match="boxes"):
        tracker.update([[0, 0, 10, 10], [NAN, 0, 10, 10]])
    with pytest.raises(ValueError, match="iou_threshold"):
        IoUTracker(iou_threshold=NAN)
    with pytest.raises(ValueError, match="max_missed"):
        IoUTracker(max_missed=-1)


def test_moving_average_is_finite_or_none():
    avg = MovingAverage(3)
    assert avg.update(1, [1e308])[0] == 1e308
    assert avg.update(1, [1e308])[0] == 1e308  # the sum overflowed
    assert avg.update(2, [NAN, 1.0]) is None  # no finite x yet: no average to act on
    np.testing.assert_allclose(avg.update(2, [3.0, 3.0]), [3.0, 2.0])
    for window in (NAN, INF, 0, 2.5, 1e300):
        with pytest.raises(ValueError, match="window"):
            MovingAverage(window)
    with pytest.raises(ValueError, match="key"):
        avg.update(NAN, [1.0])
    with pytest.raises(ValueError, match="shape"):
        avg.update(2, [1.0, 2.0, 3.0])


def _float_fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.type in ("float", float)]


PARAMS = [DiameterParams, OcclusionParams, RipenessParams, PerceptionParams, EdgeParams]


@pytest.mark.parametrize("cls", PARAMS, ids=lambda c: c.__name__)
def test_params_refuse_non_finite_numbers(cls):
    fields = _float_fields(cls)
    assert fields
    for name in fields:
        for bad in (NAN, INF, -INF):
            with pytest.raises(ValueError, match=rf"\b{name}\b"):
                cls(**{name: bad})


def test_edges_survive_huge_thresholds_and_many_points():
    from fruitnet.harvest.edges import _subpixel, extract_edges

    roi = np.ascontiguousarray(IMAGE[10:90, 20:100])
    # a threshold beyond any gradient finds nothing (OpenCV's int thresholds used to overflow)
    assert len(extract_edges(roi, EdgeParams(min_high=1e300)).points) == 0
    assert len(extract_edges(roi, EdgeParams(clahe_clip=1e300)).points) > 0
    # the sub-pixel step samples 3 points per edge point: more than OpenCV's 32767-wide maps
    rng = np.random.default_rng(0)
    pts = rng.uniform(1, 78, (12000, 2))
    normals = np.tile([1.0, 0.0], (12000, 1))
    magnitude = rng.uniform(0, 100, (80, 80)).astype(np.float32)
    out = _subpixel(pts, normals, magnitude)
    chunks = [
        _subpixel(pts[i : i + 3000], normals[:3000], magnitude) for i in range(0, 12000, 3000)
    ]
    np.testing.assert_array_equal(out, np.concatenate(chunks))  # same numbers as small batches
    assert np.abs(out - pts).max() <= 0.5 + 1e-9


class FakeDetector:
    """The scene's fruit and calyx, plus the boxes and scores it is given."""

    def __init__(self, boxes=(), scores=(), classes=(), masks=False):
        self.boxes = [FRUIT_BOX, CALYX_BOX, *boxes]
        self.scores = [0.9, 0.7, *scores]
        self.classes = [0, 1, *classes]
        self.masks = masks

    def predict(self, image):
        masks = None
        if self.masks:
            masks = np.zeros((len(self.boxes), *image.shape[:2]), bool)
            masks[0] = MASK
        return Detections(self.boxes, self.scores, self.classes, NAMES, masks, image.shape[:2])


def test_pipeline_marks_non_finite_detections_invalid():
    det = FakeDetector(
        boxes=[[NAN, 10, 40, 40], [INF, -INF, 30, 30], [5, 5, 40, 40]],
        scores=[0.9, 0.9, NAN],
        classes=[0, 0, 0],
    )
    pipe = HarvestPipeline(det, CAMERA, hand_eye=HandEye("eye_to_hand", cam_to_base=np.eye(4)))
    good, *bad = pipe(IMAGE, DEPTH)
    assert good.valid and good.decision == "harvest" and good.grasp_base_mm is not None
    assert good.diameter_mm == pytest.approx(DIAMETER_MM, rel=0.03)
    assert [r.valid for r in bad] == [False, False, False]
    assert "box" in bad[0].reason and "box" in bad[1].reason and "confidence" in bad[2].reason
    assert all(r.decision is None and r.center_cam_mm is None for r in bad)
    for rec in bad:  # JSON without NaN
        assert all(math.isfinite(v) for _, v in leaves(rec.to_dict()))
    assert draw_records(IMAGE, [good, *bad]).shape == IMAGE.shape  # invalid boxes not drawn


def test_pipeline_refuses_a_non_finite_ee_pose():
    pipe = HarvestPipeline(FakeDetector(), CAMERA, hand_eye=HandEye("eye_in_hand", np.eye(4)))
    pose = np.eye(4)
    pose[2, 3] = NAN
    with pytest.raises(ValueError, match="ee_pose"):
        pipe(IMAGE, DEPTH, ee_pose=pose)


def test_pipeline_with_huge_depth_reports_no_non_finite_numbers():
    pipe = HarvestPipeline(FakeDetector(), CAMERA, track=True)
    for _ in range(2):
        (rec,) = pipe(IMAGE, np.full((H, W), 1e308))
        assert_safe(rec)
        assert rec.center_cam_mm is None and rec.diameter_mm is None


# ============================================================================================
# 17. float and uint16 images


FUNCTIONS = {
    "estimate_diameter": lambda img: estimate_diameter(img, FRUIT_BOX, DEPTH, CAMERA),
    "occlusion_rate": lambda img: occlusion_rate(img, FRUIT_BOX),
    "colour_ripeness": lambda img: colour_ripeness(img, FRUIT_BOX),
}


@pytest.mark.parametrize("kind", ["uint16", "float01", "float255"])
@pytest.mark.parametrize("name", list(FUNCTIONS))
def test_float_and_uint16_images_give_the_uint8_numbers(name, kind):
    fn = FUNCTIONS[name]
    reference = fn(IMAGE)
    assert reference.valid
    assert fn(as_kind(IMAGE, kind)).to_dict() == reference.to_dict()


def test_pipeline_converts_float_and_uint16_frames():
    pipe = HarvestPipeline(FakeDetector(), CAMERA)
    (reference,) = pipe(IMAGE, DEPTH)
    for kind in ("uint16", "float01", "float255"):
        (rec,) = pipe(as_kind(IMAGE, kind), DEPTH)
        assert rec.to_dict() == reference.to_dict()


def _bad_images():
    nan = as_kind(IMAGE, "float01")
    nan[0, 0, 0] = NAN
    over = as_kind(IMAGE, "float255")
    over[0, 0, 1] = 300.0
    neg = as_kind(IMAGE, "float01")
    neg[5, 5, 2] = -0.2
    return {
        "nan": (nan, "finite"),
        "above 255": (over, r"\[0, 1\] or \[0, 255\]"),
        "negative": (neg, r"\[0, 1\] or \[0, 255\]"),
        "int8": (IMAGE.astype(np.int8), "dtype"),
        "bool": (IMAGE > 100, "dtype"),
        "rgba": (np.dstack([IMAGE, IMAGE[..., :1]]), "shape"),
    }


@pytest.mark.parametrize("case", list(_bad_images()))
@pytest.mark.parametrize("name", list(FUNCTIONS))
def test_unusable_images_are_invalid_with_a_reason(name, case):
    image, why = _bad_images()[case]
    res = FUNCTIONS[name](image)
    assert not res.valid and re.search(why, res.reason), res.reason


def test_pipeline_refuses_an_unusable_frame():
    with pytest.raises(ValueError, match="image"):
        HarvestPipeline(FakeDetector(), CAMERA)(_bad_images()["nan"][0], DEPTH)


# ============================================================================================
# 3. property tests: every public harvest function under NaN / inf / huge values

KINDS = ["uint8", "uint16", "float01", "float255"]


@pytest.mark.parametrize("use_mask", [False, True])
@corrupted((*FRUIT_BOX, *CALYX_BOX, *CENTER, Z_CENTER, 10.0, 0.0, 500.0, F, F, 63.5, 47.5, 420.0))
def test_property_calyx_pose(use_mask, values):
    fb, cb, fc, z, t, k, fill = split(values, 4, 4, 2, 1, 3, 4, 1)
    transform = np.eye(4)
    transform[:3, 3] = t
    camera = camera_from(k)
    for center, depth_mm in ((fc, z[0]), (None, None)):
        pose = call(
            calyx_pose,
            fb,
            cb,
            MASK if use_mask else None,
            with_depth(fill[0]),
            camera,
            transform,
            fruit_center=center,
            fruit_depth_mm=depth_mm,
            expect=("cam_to_base",),
        )
        if pose is None:
            assert not np.isfinite(t).all()
        elif pose.grasp_cam_mm is not None:
            assert all(p[2] > 0 for p in pose.grasp_cam_mm)  # in front of the camera


@corrupted((*FRUIT_BOX, 0.0, 0.0, 10.0, 10.0), (*CALYX_BOX, 100.0, 0.0, 120.0, 5.0), (0.5,))
def test_property_match_calyces(fruits, calyces, gap):
    fb, cb = np.reshape(fruits, (2, 4)), np.reshape(calyces, (2, 4))
    pairs = call(match_calyces, fb, cb, gap[0], expect=("max_gap",))
    if pairs is None:
        return
    assert len({f for f, _ in pairs}) == len(pairs) == len({c for _, c in pairs})
    for f, c in pairs:
        assert np.isfinite(fb[f]).all() and np.isfinite(cb[c]).all()


@pytest.mark.parametrize("kind", KINDS)
@corrupted((*FRUIT_BOX, F, F, 63.5, 47.5, 420.0, 0.5))
def test_property_estimate_diameter(kind, values):
    box, k, fill, pixel = split(values, 4, 4, 1, 1)
    image = with_pixel(as_kind(IMAGE, kind), pixel[0])
    res = call(estimate_diameter, image, box, with_depth(fill[0]), camera_from(k))
    if res.diameter_mm is not None:
        assert res.diameter_mm > 0 and res.depth_mm > 0
    if res.valid:
        assert res.radius_px > 0 and 0 <= res.inlier_ratio <= 1


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("use_mask", [False, True])
@corrupted((*FRUIT_BOX, *CIRCLE, 0.5))
def test_property_occlusion_rate(kind, use_mask, values):
    box, circle, pixel = split(values, 4, 3, 1)
    image = with_pixel(as_kind(IMAGE, kind), pixel[0])
    mask = MASK if use_mask else None
    for c in (circle, None):
        res = call(occlusion_rate, image, box, mask, None, c)
        for v in (res.colour, res.mask, res.fused):
            assert v is None or 0 <= v <= 1


@pytest.mark.parametrize("kind", KINDS)
@corrupted((*FRUIT_BOX, 0.5))
def test_property_colour_ripeness(kind, values):
    box, pixel = split(values, 4, 1)
    image = with_pixel(as_kind(IMAGE, kind), pixel[0])
    res = call(colour_ripeness, image, box, None, "tomato")
    assert res.score is None or 0 <= res.score <= 1
    assert res.mean_rgb is None or all(0 <= v <= 255 for v in res.mean_rgb)


@pytest.mark.parametrize(
    "name", ["ripe", "Unripe_apple", "", None, NAN, INF, 1e300, -1.0, b"ripe", 3]
)
def test_property_class_ripeness(name):
    assert class_ripeness(name) in (None, 0.0, 1.0)


@pytest.mark.parametrize("exploring", [False, True])
@pytest.mark.parametrize("known_occlusion", [False, True])
@corrupted((0.9, 0.1, 0.6, 0.4, 0.8))
def test_property_decide(exploring, known_occlusion, values):
    confidence, occlusion, *thresholds = values
    params = call(
        lambda: PerceptionParams(*thresholds), expect=tuple(_float_fields(PerceptionParams))
    )
    occ = occlusion if known_occlusion else None
    d = call(decide, confidence, occ, exploring, params, expect=("confidence", "occlusion"))
    if d is None:
        return
    assert d.action in tuple(Action) and d.reason
    assert 0 <= confidence <= 1 and (occ is None or 0 <= occ <= 1)
    p = params or PerceptionParams()
    if d.action is Action.HARVEST:
        assert confidence >= p.explore_confidence and (occ is None or occ <= p.explore_occlusion)
    if d.action is Action.STOP:
        assert confidence >= p.stop_confidence


@pytest.mark.parametrize("kind", ["float", "uint16"])
@corrupted((*FRUIT_BOX, 0.5, 5.0, 420.0, F))
def test_property_robust_and_box_centre_depth(kind, values):
    box, (central, min_valid, fill, focal) = split(values, 4, 4)
    depth = with_depth(fill)
    if kind == "uint16":
        depth = np.clip(np.nan_to_num(depth), 0, 65535).astype(np.uint16)
    for z in (
        call(robust_depth, depth, box, central, min_valid, expect=("central", "min_valid")),
        call(box_centre_depth, depth, box, focal, central, expect=("focal", "central")),
    ):
        assert z is None or (math.isfinite(z) and z > 0)


@corrupted((1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0), (10.0, -20.0, 300.0))
def test_property_rigid_transform(rotation, translation):
    call(
        rigid_transform,
        np.reshape(rotation, (3, 3)),
        translation,
        expect=("rotation", "translation"),
    )


RT = rigid_transform([[0, -1, 0], [1, 0, 0], [0, 0, 1]], [10.0, -20.0, 300.0])


@corrupted(tuple(RT[:3].reshape(-1)), (1.0, 2.0, 3.0, -50.0, 20.0, 800.0))
def test_property_apply_and_invert_transform(top, points):
    t = np.vstack([np.reshape(top, (3, 4)), [0, 0, 0, 1]])
    call(apply_transform, t, np.reshape(points, (2, 3)), expect=("transform", "points"))
    call(invert_transform, t, expect=("transform",))


@corrupted((10.0, 0.0, 50.0), (100.0, 200.0, 300.0), (1.0, 2.0, 400.0))
def test_property_hand_eye(t_ee_cam, t_base_ee, point):
    names = ("cam_to_ee", "cam_to_base", "ee_pose", "points", "transform", "translation")
    hand = call(lambda: HandEye("eye_in_hand", rigid_transform(translation=t_ee_cam)), expect=names)
    t = np.eye(4)
    t[:3, 3] = t_ee_cam
    fixed = call(lambda: HandEye("eye_to_hand", cam_to_base=t), expect=names)
    ee = np.eye(4)
    ee[:3, 3] = t_base_ee
    for h in (hand, fixed):
        if h is not None:
            call(h.to_base, np.array(point), ee, expect=names)


@corrupted((F, F, 63.5, 47.5, W, H, 0.1, -0.05, 0.0, 0.0, 0.01))
def test_property_intrinsics(values):
    fx, fy, cx, cy, w, h, *dist = values
    cam = call(
        Intrinsics,
        fx,
        fy,
        cx,
        cy,
        w,
        h,
        dist,
        expect=("fx", "fy", "cx", "cy", "width", "height", "dist"),
    )
    if cam is not None:
        assert cam.fx > 0 and cam.fy > 0 and cam.width >= 0 and cam.height >= 0


@corrupted((0.0, 0.0, 20.0, 20.0, 50.0, 50.0, 80.0, 80.0), (0.3, 3.0))
def test_property_iou_tracker(boxes, settings_):
    tracker = call(IoUTracker, *settings_, expect=("iou_threshold", "max_missed"))
    tracker = tracker or IoUTracker()
    first = np.array([[0, 0, 20, 20], [50, 50, 80, 80.0]])
    tracker.update(first)
    ids = call(tracker.update, np.reshape(boxes, (2, 4)), expect=("boxes",))
    if ids is not None:
        assert ids.dtype == np.int64 and len(set(ids.tolist())) == 2 and (ids >= 0).all()


@corrupted((3.0,), (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0))
def test_property_moving_average(window, values):
    avg = call(MovingAverage, window[0], expect=("window",)) or MovingAverage(3)
    frames = np.reshape(values, (4, 2))
    for i, v in enumerate(frames):
        out = call(avg.update, 5, v)
        recent = frames[max(0, i + 1 - avg.window) : i + 1]
        finite = np.where(np.isfinite(recent), recent, np.nan)
        if out is None:
            assert not np.isfinite(recent).any(axis=0).all()
        else:
            assert (out >= np.nanmin(finite, 0)).all() and (out <= np.nanmax(finite, 0)).all()


@corrupted((0.1, 0.2, 0.15, 0.5, 0.4, 0.45, 0.3, 0.3, 0.3, 0.8, 0.6, 0.7), (0.1,))
def test_property_calibrate_occlusion(samples, step):
    cal = call(
        calibrate_occlusion,
        np.reshape(samples, (4, 3)).tolist(),
        step[0],
        expect=("sample", "step"),
    )
    if cal is not None:
        assert cal.n_samples == 4 and all(0 < w < 1 for w in cal.weights)


@corrupted((0.3, 0.8, 1.0, 0.0, 0.9, 0.7, 17.0, 0.85, 0.25, 1.0, 0.3), max_examples=30)
def test_property_fit_occlusion_calibrator(values):
    """One corrupted sample among valid ones: refused by name, or a calibrator whose value for
    that sample is a rate."""
    pytest.importorskip("sklearn")
    from fruitnet.harvest.occlusion_calibrator import AMODAL_FEATURES

    rng = np.random.default_rng(0)
    good = [(dict(zip(AMODAL_FEATURES, rng.uniform(0, 1, len(AMODAL_FEATURES)))), float(t))
            for t in rng.uniform(0, 1, 59)]  # fmt: skip
    feats = dict(zip(AMODAL_FEATURES, values[:-1]))
    cal = call(fit_occlusion_calibrator, good + [(feats, values[-1])], n_estimators=5,
               expect=("sample", "features"))  # fmt: skip
    if cal is not None:
        out = call(cal.predict, feats, expect=("features",))
        if out is not None:
            assert out.shape == (1,) and 0.0 <= out[0] <= 1.0


@pytest.mark.parametrize("cls", PARAMS, ids=lambda c: c.__name__)
def test_property_params_fields(cls):
    """Each float parameter set to each bad value: refused by name, or the method stays safe."""
    for name in _float_fields(cls):
        for bad in NASTY:
            params = call(cls, expect=(name,), **{name: bad})
            if params is None:
                continue
            if cls is DiameterParams:
                call(estimate_diameter, IMAGE, FRUIT_BOX, DEPTH, CAMERA, params)
            elif cls is EdgeParams:
                call(
                    estimate_diameter, IMAGE, FRUIT_BOX, DEPTH, CAMERA, DiameterParams(edges=params)
                )
            elif cls is OcclusionParams:
                call(occlusion_rate, IMAGE, FRUIT_BOX, MASK, params)
            elif cls is RipenessParams:
                call(colour_ripeness, IMAGE, FRUIT_BOX, None, None, params)
            else:
                call(decide, 0.7, 0.3, False, params)


@pytest.mark.parametrize("kind", ["uint8", "float01"])
@pytest.mark.parametrize("masks", [False, True])
@corrupted((*FRUIT_BOX, 0.9, *CALYX_BOX, 420.0, 100.0, 0.0, 50.0, 0.5), max_examples=20)
def test_property_pipeline(kind, masks, values):
    box, score, calyx, fill, t, pixel = split(values, 4, 1, 4, 1, 3, 1)
    det = FakeDetector(boxes=[box, calyx], scores=[score[0], 0.6], classes=[0, 1], masks=masks)
    hand = HandEye("eye_in_hand", cam_to_ee=np.eye(4))
    pipe = HarvestPipeline(det, CAMERA, hand_eye=hand, track=True, window=3)
    ee = np.eye(4)
    ee[:3, 3] = t
    image = with_pixel(as_kind(IMAGE, kind), pixel[0])
    for _ in range(2):
        records = call(pipe, image, with_depth(fill[0]), ee, expect=("ee_pose", "image"))
        if records is None:
            return
        for rec in records:
            assert_safe(rec)
            if rec.decision in ("harvest", "stop"):
                assert rec.valid and 0 <= rec.confidence <= 1
            assert all(math.isfinite(v) for _, v in leaves(rec.to_dict()))
        assert records[0].valid and records[0].diameter_mm is not None


COVERED = {
    "calyx_pose": test_property_calyx_pose,
    "match_calyces": test_property_match_calyces,
    "estimate_diameter": test_property_estimate_diameter,
    "occlusion_rate": test_property_occlusion_rate,
    "calibrate_occlusion": test_property_calibrate_occlusion,
    "fit_occlusion_calibrator": test_property_fit_occlusion_calibrator,
    "colour_ripeness": test_property_colour_ripeness,
    "class_ripeness": test_property_class_ripeness,
    "decide": test_property_decide,
    "robust_depth": test_property_robust_and_box_centre_depth,
    "box_centre_depth": test_property_robust_and_box_centre_depth,
    "rigid_transform": test_property_rigid_transform,
    "apply_transform": test_property_apply_and_invert_transform,
    "invert_transform": test_property_apply_and_invert_transform,
    "IoUTracker": test_property_iou_tracker,
    "MovingAverage": test_property_moving_average,
    "HarvestPipeline": test_property_pipeline,
    "Intrinsics": test_property_intrinsics,
    "HandEye": test_property_hand_eye,
}


def test_every_public_harvest_function_has_a_property_test():
    import fruitnet.harvest as harvest

    functions = {n for n in harvest.__all__ if inspect.isfunction(getattr(harvest, n))}
    missing = functions - set(COVERED)
    assert not missing, f"public harvest functions without a property test: {sorted(missing)}"
