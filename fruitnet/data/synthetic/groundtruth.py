"""Ground truth of a rendered frame: per-object masks (RLE), boxes, occlusion, geometry, pose.

Object ids follow :func:`render.render`: fruit ``2i``, its calyx ``2i + 1``. A fruit's visible
mask includes its own calyx pixels (the calyx is part of the fruit surface). Boxes are pixel
``[x1, y1, x2, y2]`` with exclusive ``x2, y2`` (max index + 1). A fruit is labelled when its
visible area is at least 5% of its amodal area and at least 16 px; a calyx when at least 30% and
16 px of it are visible. ``calyx_px`` is where the calyx is drawn: ``centre_px + r_px·(dx, dy)``
of its 3-D direction (the weak-perspective disc model of :mod:`camera`). ``cultivar`` is the
apple colour variety of :mod:`scene` (``red``/``green``/``yellow``; ``None`` for tomatoes, and a
calyx carries its fruit's).
"""

from __future__ import annotations

import math

import numpy as np
from pycocotools import mask as mask_utils

from fruitnet.data.synthetic.camera import sphere_radius_px
from fruitnet.data.synthetic.render import CALYX_OUTER, Frame, calyx_point
from fruitnet.data.synthetic.scene import CLASSES, Scene

MIN_VISIBLE_FRACTION = 0.05
MIN_VISIBLE_PIXELS = 16
MIN_CALYX_FRACTION = 0.3


def encode_rle(mask: np.ndarray) -> dict:
    """pycocotools RLE with ``counts`` as str."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}


def decode_rle(rle: dict) -> np.ndarray:
    """Inverse of :func:`encode_rle` → bool ``[H, W]``."""
    return mask_utils.decode({"size": rle["size"], "counts": rle["counts"].encode()}).astype(bool)


def mask_box(mask: np.ndarray) -> list[int]:
    """Tight ``[x1, y1, x2, y2]`` (exclusive ends) of a mask; zeros when empty."""
    ys, xs = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
    if not len(xs):
        return [0, 0, 0, 0]
    return [int(xs[0]), int(ys[0]), int(xs[-1]) + 1, int(ys[-1]) + 1]


def _r(v, nd: int = 4):
    return [round(float(x), nd) for x in v]


def _common(obj_id, cls_name, names, kind, amodal, visible, image, labeled_frac) -> dict:
    a, v = int(amodal.sum()), int(visible.sum())
    labeled = v >= MIN_VISIBLE_PIXELS and v >= labeled_frac * a
    return {
        "id": obj_id,
        "class_id": names.index(cls_name),
        "class_name": cls_name,
        "kind": kind,
        "labeled": bool(labeled),
        "amodal_box": mask_box(amodal),
        "visible_box": mask_box(visible),
        "visible_mask": encode_rle(visible),
        "amodal_mask": encode_rle(amodal),
        "occlusion": round(1.0 - v / a, 6) if a else 1.0,
        "mean_rgb": _r(image[visible].mean(0), 2) if v else None,
    }


def _no_calyx() -> dict:
    return {
        "calyx_px": None,
        "calyx_visible": False,
        "calyx_cam_mm": None,
        "pose_vector_px": None,
        "pose_angle_deg": None,
        "pose_vector_cam_mm": None,
    }


def build_ground_truth(scene: Scene, frame: Frame) -> dict:
    """The per-image ground-truth dict (schema in the package docs); paths are left ``None``."""
    cam = scene.camera
    h, w = cam.height, cam.width
    names = CLASSES[scene.kind]
    objects = []
    for i, f in enumerate(scene.fruits):
        layer = frame.layers.get(2 * i)
        if layer is None:
            continue
        amodal = np.zeros((h, w), bool)
        mh, mw = layer.mask.shape
        amodal[layer.y0 : layer.y0 + mh, layer.x0 : layer.x0 + mw] = layer.mask
        visible = (frame.ids == 2 * i) | (frame.ids == 2 * i + 1)
        u, v = cam.camera_to_pixel(f.center[None])[0]
        r = sphere_radius_px(cam, f.diameter, f.center[2])
        fruit = _common(
            2 * i, f.class_name, names, "fruit", amodal, visible, frame.image, MIN_VISIBLE_FRACTION
        )
        fruit.update(
            {
                "center_px": _r([u, v]),
                "radius_px": round(float(r), 3),
                "diameter_px": round(float(2 * r), 3),
                "diameter_mm": round(float(f.diameter), 3),
                "depth_mm": round(float(f.center[2]), 3),
                "center_cam_mm": _r(f.center),
                "ripeness": round(float(f.ripeness), 4),
                "cultivar": f.cultivar,
            }
        )
        fruit.update(_no_calyx())
        calyx_obj = None
        if f.calyx_dir is not None:
            cu, cv_ = u + r * f.calyx_dir[0], v + r * f.calyx_dir[1]
            # The calyx's camera point is where the image and the depth map put it: the drawn
            # pixel back-projected at the sphere-surface depth, so 2-D and 3-D GT agree.
            c3 = cam.pixel_to_camera([cu, cv_], calyx_point(f)[2])
            dx, dy = u - cu, v - cv_
            clayer = frame.layers.get(2 * i + 1)
            if clayer is not None:
                camodal = np.zeros((h, w), bool)
                ch, cw = clayer.mask.shape
                camodal[clayer.y0 : clayer.y0 + ch, clayer.x0 : clayer.x0 + cw] = clayer.mask
                calyx_obj = _common(
                    2 * i + 1,
                    "calyx",
                    names,
                    "calyx",
                    camodal,
                    frame.ids == 2 * i + 1,
                    frame.image,
                    MIN_CALYX_FRACTION,
                )
                calyx_obj.update(
                    {
                        "center_px": _r([cu, cv_]),
                        "radius_px": round(float(CALYX_OUTER * r), 3),
                        "diameter_px": round(float(2 * CALYX_OUTER * r), 3),
                        "diameter_mm": round(float(CALYX_OUTER * f.diameter), 3),
                        "depth_mm": round(float(c3[2]), 3),
                        "center_cam_mm": _r(c3),
                        "ripeness": round(float(f.ripeness), 4),
                        "cultivar": f.cultivar,
                    }
                )
                calyx_obj.update(_no_calyx())
            fruit.update(
                {
                    "calyx_px": _r([cu, cv_]),
                    "calyx_visible": bool(calyx_obj and calyx_obj["labeled"]),
                    "calyx_cam_mm": _r(c3),
                    "pose_vector_px": _r([dx, dy]),
                    "pose_angle_deg": round(math.degrees(math.atan2(dy, dx)), 3),
                    "pose_vector_cam_mm": _r(f.center - c3),
                }
            )
        objects.append(fruit)
        if calyx_obj is not None:
            objects.append(calyx_obj)
    return {
        "image": None,
        "depth": None,
        "width": w,
        "height": h,
        "camera": {k: cam.to_dict()[k] for k in ("fx", "fy", "cx", "cy", "dist")},
        "objects": objects,
    }


def yolo_lines(gt: dict) -> list[str]:
    """YOLO rows ``cls cx cy w h`` (6 decimals) of the labelled objects' visible boxes."""
    w, h = gt["width"], gt["height"]
    rows = []
    for o in gt["objects"]:
        if not o["labeled"]:
            continue
        x1, y1, x2, y2 = o["visible_box"]
        rows.append(
            f"{o['class_id']} {(x1 + x2) / 2 / w:.6f} {(y1 + y2) / 2 / h:.6f} "
            f"{(x2 - x1) / w:.6f} {(y2 - y1) / h:.6f}"
        )
    return rows
