"""Fruit pose from the calyx and the grasp points it implies.

Method of Zhuang et al., Horticulturae 2026 (YOLOv8s-ECC), Sect. 2.3.

The pose vector runs from the calyx centre to the fruit centre; in the image its angle is
``atan2(dy, dx)`` in degrees with ``x`` right and ``y`` down (so +90° points down the image).
The grasp points are where the line through the fruit centre, perpendicular to the pose vector,
meets the fruit contour: the ellipse inscribed in the fruit box, or the outer contour of the mask
when one is given. In 3-D, the fruit centre and the grasp points (which lie on the fruit's
silhouette, i.e. at about the centre's depth) use the fruit-centre depth; the calyx, which sits on
the visible surface, uses the median depth of its own box.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from fruitnet.harvest.camera import Intrinsics, box_centre_depth, robust_depth
from fruitnet.harvest.inputs import drop_non_finite, is_finite
from fruitnet.harvest.transforms import check_transform, try_apply_transform

__all__ = ["CalyxPose", "box_center", "calyx_pose", "contour_line_points", "match_calyces"]


@dataclass
class CalyxPose:
    """Pose and grasp points of one fruit.

    Attributes:
        fruit_center_px: Fruit centre ``(u, v)``.
        calyx_center_px: Calyx centre ``(u, v)``.
        vector_px: Calyx → fruit centre ``(dx, dy)`` in pixels.
        angle_deg: ``atan2(dy, dx)`` in degrees, in ``(-180, 180]``.
        grasp_px: The two grasp points ``[[u, v], [u, v]]``.
        contour: ``"ellipse"`` or ``"mask"``, the contour the grasp points lie on.
        vector_cam_mm: Calyx → fruit centre in the camera frame (mm).
        grasp_cam_mm: Grasp points in the camera frame (mm).
        grasp_base_mm: Grasp points in the robot base frame (mm).
        vector_base_mm: Pose vector rotated into the base frame.
        valid: True when the 2-D pose exists (every number in a valid pose is finite: a value
            that cannot be computed finitely is ``None`` and the reason says why).
        reason: Why something is missing (empty when everything asked for was computed).
    """

    fruit_center_px: tuple[float, float] | None = None
    calyx_center_px: tuple[float, float] | None = None
    vector_px: tuple[float, float] | None = None
    angle_deg: float | None = None
    grasp_px: list[list[float]] | None = None
    contour: str = ""
    vector_cam_mm: list[float] | None = None
    grasp_cam_mm: list[list[float]] | None = None
    grasp_base_mm: list[list[float]] | None = None
    vector_base_mm: list[float] | None = None
    valid: bool = False
    reason: str = ""

    def to_dict(self) -> dict:
        """JSON-ready mapping."""
        return asdict(self)


def box_center(box: np.ndarray) -> np.ndarray:
    """Centre ``(u, v)`` of ``xyxy`` box(es) ``[..., 4]``, in pixel-centre coordinates.

    Boxes use pixel-edge coordinates (``x2, y2`` exclusive, as detectors and the synthetic
    generator write them) while points use OpenCV's pixel-centre coordinates, hence ``- 0.5``.
    """
    b = np.asarray(box, np.float64)
    return np.stack([(b[..., 0] + b[..., 2] - 1) / 2, (b[..., 1] + b[..., 3] - 1) / 2], axis=-1)


def _ellipse_line(box: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
    """Both intersections of ``origin + t·direction`` with the ellipse inscribed in ``box``."""
    a, b = (box[2] - box[0]) / 2, (box[3] - box[1]) / 2
    if a <= 0 or b <= 0:
        return None
    o = (origin - box_center(box)) / (a, b)
    d = direction / (a, b)
    qa, qb, qc = d @ d, 2 * o @ d, o @ o - 1
    with np.errstate(over="ignore", invalid="ignore"):  # huge coordinates: caught below
        disc = qb * qb - 4 * qa * qc
        if not np.isfinite(disc) or disc < 0 or qa == 0:
            return None
        root = np.sqrt(disc)
        ts = np.array([(-qb + root) / (2 * qa), (-qb - root) / (2 * qa)])
        points = origin + ts[:, None] * direction
    return points if np.isfinite(points).all() else None


def contour_line_points(
    mask: np.ndarray, origin: np.ndarray, direction: np.ndarray
) -> np.ndarray | None:
    """Farthest crossings, on each side of ``origin``, of a line with a mask's outer contour.

    Returns:
        ``[[u, v] (t > 0), [u, v] (t < 0)]`` or ``None`` when the line misses a side.
    """
    m = np.asarray(mask, np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    poly = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    if len(poly) < 3:
        return None
    p, q = poly, np.roll(poly, -1, axis=0)
    e = q - p
    # solve origin + t·direction = p + s·e for every segment at once
    den = direction[0] * e[:, 1] - direction[1] * e[:, 0]
    w = p - origin
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / den
    s = (w[:, 0] * direction[1] - w[:, 1] * direction[0]) / den
    ok &= (s >= 0) & (s <= 1)
    if not (ok & (t > 0)).any() or not (ok & (t < 0)).any():
        return None
    t_pos = t[ok & (t > 0)].max()
    t_neg = t[ok & (t < 0)].min()
    # the contour runs through pixel centres; push out half a pixel to the mask's outer edge
    t_pos, t_neg = t_pos + 0.5, t_neg - 0.5
    points = origin + np.array([t_pos, t_neg])[:, None] * direction
    return points if np.isfinite(points).all() else None


def calyx_pose(
    fruit_box: np.ndarray,
    calyx_box: np.ndarray,
    mask: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    camera: Intrinsics | None = None,
    cam_to_base: np.ndarray | None = None,
    fruit_center: tuple[float, float] | None = None,
    fruit_depth_mm: float | None = None,
) -> CalyxPose:
    """Pose vector, angle and grasp points of one fruit/calyx pair.

    Args:
        fruit_box: Fruit ``xyxy`` box in pixels.
        calyx_box: Calyx ``xyxy`` box in pixels.
        mask: Optional ``[H, W]`` bool fruit mask (grasp points on its contour).
        depth: Optional ``[H, W]`` depth in mm (for the 3-D outputs).
        camera: Intrinsics (for the 3-D outputs).
        cam_to_base: Optional 4×4 ``T_base_cam`` (for the base-frame outputs).
        fruit_center: Fruit centre override (e.g. the fitted circle centre); default: box centre.
        fruit_depth_mm: Fruit-centre depth override (e.g. the diameter step's sphere-corrected
            depth); default: median box depth plus the fruit radius.

    Returns:
        A :class:`CalyxPose`, invalid with a reason for degenerate or non-finite input (boxes,
        ``fruit_center``). A ``fruit_depth_mm`` that is not a positive finite depth, or 3-D
        values that overflow, leave the 3-D outputs ``None`` with the reason.

    Raises:
        ValueError: when ``cam_to_base`` is not a finite 4×4 transform.
    """
    if cam_to_base is not None:
        cam_to_base = check_transform(cam_to_base, "calyx_pose: cam_to_base")
    fb = np.asarray(fruit_box, np.float64).reshape(-1)
    cb = np.asarray(calyx_box, np.float64).reshape(-1)
    if fb.size != 4 or cb.size != 4 or not (np.isfinite(fb).all() and np.isfinite(cb).all()):
        return CalyxPose(reason="boxes must be 4 finite numbers x1, y1, x2, y2")
    if fb[2] - fb[0] < 1 or fb[3] - fb[1] < 1:
        return CalyxPose(reason="empty fruit box")
    if fruit_center is None:
        fc = box_center(fb)
    else:
        fc = np.asarray(fruit_center, np.float64).reshape(-1)
        if fc.size != 2 or not np.isfinite(fc).all():
            return CalyxPose(
                reason=f"fruit_center must be 2 finite numbers u, v, got {fc.tolist()}"
            )
    cc = box_center(cb)
    with np.errstate(over="ignore", invalid="ignore"):
        vec = fc - cc
        length = float(np.hypot(*vec))
    if not (np.isfinite(fc).all() and np.isfinite(cc).all() and np.isfinite(length)):
        return CalyxPose(reason="box coordinates too large: the pose vector overflows float64")
    out = CalyxPose(
        fruit_center_px=(float(fc[0]), float(fc[1])), calyx_center_px=(float(cc[0]), float(cc[1]))
    )
    if length < 1e-6:
        out.reason = "calyx centre coincides with the fruit centre: pose direction undefined"
        return out
    out.vector_px = (float(vec[0]), float(vec[1]))
    out.angle_deg = float(np.degrees(np.arctan2(vec[1], vec[0])))
    out.valid = True
    normal = np.array([-vec[1], vec[0]]) / length
    reasons = []
    grasp, out.contour = None, "ellipse"
    if mask is not None:
        grasp = contour_line_points(mask, fc, normal)
        if grasp is None:
            reasons.append("line misses the mask contour; grasp points on the box ellipse")
        else:
            out.contour = "mask"
    if grasp is None:
        grasp = _ellipse_line(fb, fc, normal)
    if grasp is None:
        reasons.append("fruit centre outside the fruit contour: no grasp points")
    else:
        out.grasp_px = grasp.tolist()
    if depth is not None or fruit_depth_mm is not None:
        reasons += _add_3d(out, fb, cb, grasp, depth, camera, cam_to_base, fruit_depth_mm)
        dropped = drop_non_finite(out, _3D_FIELDS)
        if dropped:
            reasons.append(f"{', '.join(dropped)} overflow float64: left out")
    out.reason = "; ".join(reasons)
    return out


_3D_FIELDS = ("vector_cam_mm", "grasp_cam_mm", "grasp_base_mm", "vector_base_mm")


def _add_3d(
    out: CalyxPose,
    fb: np.ndarray,
    cb: np.ndarray,
    grasp: np.ndarray | None,
    depth: np.ndarray | None,
    camera: Intrinsics | None,
    cam_to_base: np.ndarray | None,
    fruit_depth_mm: float | None,
) -> list[str]:
    if camera is None:
        return ["3-D pose needs camera intrinsics"]
    z_fruit = fruit_depth_mm
    if z_fruit is not None and not (is_finite(z_fruit) and z_fruit > 0):
        return [f"fruit_depth_mm must be a positive finite depth, got {z_fruit}: no 3-D outputs"]
    if z_fruit is None and depth is not None:
        z_fruit = box_centre_depth(depth, fb, camera.focal)
    if z_fruit is None:
        return ["no valid depth on the fruit"]
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is dropped by the caller
        fruit_cam = camera.pixel_to_camera(np.array(out.fruit_center_px), z_fruit)
        reasons = []
        if grasp is not None:
            grasp_cam = camera.pixel_to_camera(grasp, z_fruit)
            out.grasp_cam_mm = grasp_cam.tolist()
            if cam_to_base is not None and np.isfinite(grasp_cam).all():
                base = try_apply_transform(cam_to_base, grasp_cam)
                out.grasp_base_mm = None if base is None else base.tolist()
        z_calyx = None if depth is None else robust_depth(depth, cb, central=0.6, min_valid=1)
        if z_calyx is None:
            reasons.append("no valid depth on the calyx: no 3-D pose vector")
        else:
            vec = fruit_cam - camera.pixel_to_camera(np.array(out.calyx_center_px), z_calyx)
            out.vector_cam_mm = vec.tolist()
            if cam_to_base is not None:
                out.vector_base_mm = (cam_to_base[:3, :3] @ vec).tolist()
    return reasons


def match_calyces(
    fruit_boxes: np.ndarray, calyx_boxes: np.ndarray, max_gap: float = 0.5
) -> list[tuple[int, int]]:
    """Pair calyx detections with fruits, at most one calyx per fruit (optimal assignment).

    Cost of a pair: ``|c_calyx - c_fruit| / r_fruit`` plus 1 when the calyx centre lies outside
    the fruit box (so inside always wins over nearer-but-outside); pairs whose calyx centre is more
    than ``max_gap · r_fruit`` outside the box are not allowed. ``r_fruit`` is half the box's
    longer side.

    Boxes holding NaN or infinity (and pairs whose cost overflows) are never matched.

    Returns:
        ``(fruit_index, calyx_index)`` pairs, sorted by fruit index.

    Raises:
        ValueError: when ``max_gap`` is NaN or negative.
    """
    if not max_gap >= 0:
        raise ValueError(f"match_calyces: max_gap must be a number >= 0, got {max_gap}")
    fb = np.asarray(fruit_boxes, np.float64).reshape(-1, 4)
    cb = np.asarray(calyx_boxes, np.float64).reshape(-1, 4)
    if not len(fb) or not len(cb):
        return []
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite pairs are not allowed below
        fc, cc = box_center(fb), box_center(cb)
        radius = np.maximum(np.maximum(fb[:, 2] - fb[:, 0], fb[:, 3] - fb[:, 1]) / 2, 1e-6)
        dist = np.hypot(*(cc[None] - fc[:, None]).transpose(2, 0, 1)) / radius[:, None]
        gx = np.maximum(
            np.maximum(fb[:, None, 0] - cc[None, :, 0], cc[None, :, 0] - fb[:, None, 2]), 0
        )
        gy = np.maximum(
            np.maximum(fb[:, None, 1] - cc[None, :, 1], cc[None, :, 1] - fb[:, None, 3]), 0
        )
        gap = np.hypot(gx, gy) / radius[:, None]
        cost = dist + (gap > 0)
    finite = np.isfinite(fb).all(1)[:, None] & np.isfinite(cb).all(1)[None, :]
    allowed = (gap <= max_gap) & finite & np.isfinite(cost)
    rows, cols = linear_sum_assignment(np.where(allowed, cost, 1e6))
    return sorted((int(r), int(c)) for r, c in zip(rows, cols) if allowed[r, c])
