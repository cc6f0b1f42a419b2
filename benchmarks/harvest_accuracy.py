"""Accuracy and speed of the harvest post-processors on the synthetic orchard's ground truth.

Renders scenes with :func:`fruitnet.data.synthetic.render_scene` (in memory) and reports:

* diameter: relative error of ``estimate_diameter`` (GT amodal and visible boxes) against
  OpenCV's ``minEnclosingCircle`` and ``fitEllipse`` on the same edge points, and the millimetre
  error with the rendered depth and exact intrinsics (centre- and surface-depth conventions);
  the time per fruit is measured by ``benchmarks/diameter_speed.py``;
* occlusion: RMSE of the colour, mask (GT visible mask) and fused estimates, overall and by
  band, with fusion weights calibrated on one split and reported on another;
* calyx pose (tomato): angle error and grasp-point error with GT boxes, and the calyx matcher;
* 3-D centre error and ripeness agreement.

Usage::

    python benchmarks/harvest_accuracy.py [--scenes 40] [--imgsz 640] [--out results.json]
"""

from __future__ import annotations

# ruff: noqa: E402
import common

common.one_core_environment()  # before numpy loads

import argparse
import json
import time

import cv2
import numpy as np

from fruitnet.data.synthetic import decode_rle, render_scene
from fruitnet.harvest.calyx import calyx_pose, match_calyces
from fruitnet.harvest.camera import Intrinsics
from fruitnet.harvest.diameter import DiameterParams, estimate_diameter, roi_window
from fruitnet.harvest.edges import extract_edges
from fruitnet.harvest.occlusion import OcclusionParams, calibrate_occlusion, occlusion_rate
from fruitnet.harvest.ripeness import colour_ripeness

BANDS = [(0.0, 0.1), (0.1, 0.3), (0.3, 0.5), (0.5, 1.01)]
# the operator sets the hue ranges for the variety grown (red: Zhang et al., Sensors 2026)
VARIETY_HUES = {"red": ((0, 15), (165, 180)), "yellow": ((10, 35),), "green": ((22, 55),)}


def scenes(kind: str, n: int, seed0: int, imgsz: int):
    for i in range(n):
        image, depth, gt = render_scene(seed0 + i, imgsz, kind)
        yield image, depth, gt, Intrinsics.from_dict(gt, source="gt")


def in_frame(o: dict, w: int, h: int) -> bool:
    (u, v), r = o["center_px"], o["radius_px"]
    return u - r >= 0 and v - r >= 0 and u + r <= w - 1 and v + r <= h - 1


def variety(mean_rgb) -> str:
    """red / yellow / green from the hue of the fruit's mean visible colour."""
    rgb = np.uint8([[np.clip(mean_rgb, 0, 255)]])
    hue = int(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[0, 0, 0])
    return "red" if hue < 12 or hue > 165 else ("yellow" if hue < 24 else "green")


def stats(errors) -> dict:
    e = np.asarray([x for x in errors if x is not None and np.isfinite(x)], np.float64)
    if not e.size:
        return {"n": 0}
    return {
        "n": int(e.size),
        "median": float(np.median(e)),
        "mean": float(e.mean()),
        "p90": float(np.percentile(e, 90)),
    }


def opencv_fits(roi: np.ndarray) -> dict:
    """minEnclosingCircle / fitEllipse diameters on our edge points of ``roi``."""
    pts = extract_edges(roi).points.astype(np.float32)
    if len(pts) < 5:
        return {"mec": None, "ellipse": None}
    _, r = cv2.minEnclosingCircle(pts)
    (_, _), (a, b), _ = cv2.fitEllipse(pts)
    return {"mec": 2 * r, "ellipse": 0.5 * (a + b)}


def roi_of(image: np.ndarray, box, margin: float = 0.1) -> np.ndarray:
    """The ROI ``estimate_diameter`` measures in (:func:`fruitnet.harvest.diameter.roi_window`)."""
    x1, y1, x2, y2 = roi_window(box, image.shape, margin)
    return np.ascontiguousarray(image[y1:y2, x1:x2])


def bench_diameter(args) -> dict:
    rows = {f"{m}_{b}": [] for b in ("amodal", "visible") for m in ("ours", "mec", "ellipse")}
    mm = {"centre": [], "surface": []}
    pos_err, total = [], 0
    surface = DiameterParams(depth_reference="surface")
    for kind in ("apple", "tomato"):
        for image, depth, gt, cam in scenes(kind, args.scenes, args.seed, args.imgsz):
            h, w = image.shape[:2]
            for o in gt["objects"]:
                if o["kind"] != "fruit" or not o["labeled"] or o["occlusion"] > 0.3:
                    continue
                if not in_frame(o, w, h) or o["diameter_px"] < 16:
                    continue
                total += 1
                d_true, vis = o["diameter_px"], decode_rle(o["visible_mask"])
                for bname in ("amodal", "visible"):
                    box = o[f"{bname}_box"]
                    res = estimate_diameter(image, box, depth, cam, mask=vis)
                    err = abs(res.diameter_px - d_true) / d_true if res.valid else np.inf
                    rows[f"ours_{bname}"].append(err)
                    for m, d in opencv_fits(roi_of(image, box)).items():
                        rows[f"{m}_{bname}"].append(
                            np.inf if d is None else abs(d - d_true) / d_true
                        )
                    if bname != "amodal" or not res.valid:
                        continue
                    if res.diameter_mm is not None:
                        mm["centre"].append(abs(res.diameter_mm / o["diameter_mm"] - 1))
                        c = cam.pixel_to_camera(np.array(res.center_px), res.depth_mm)
                        pos_err.append(float(np.linalg.norm(c - o["center_cam_mm"])))
                    rs = estimate_diameter(image, box, depth, cam, surface, mask=vis)
                    if rs.diameter_mm is not None:
                        mm["surface"].append(abs(rs.diameter_mm / o["diameter_mm"] - 1))
    return {
        "fruits": total,
        "rel_error_px": {
            k: stats(v) | {"invalid": int(np.isinf(v).sum())} for k, v in rows.items()
        },
        "rel_error_mm": {k: stats(v) for k, v in mm.items()},
        "center_cam_error_mm": stats(pos_err),
    }


def occlusion_samples(kind: str, n: int, seed0: int, imgsz: int) -> list[dict]:
    out = []
    for image, _, gt, _ in scenes(kind, n, seed0, imgsz):
        h, w = image.shape[:2]
        for o in gt["objects"]:
            if o["kind"] != "fruit" or not o["labeled"]:
                continue
            var = (
                variety(o["mean_rgb"])
                if kind == "apple"
                else ("red" if o["class_name"] == "tomato_ripe" else "green")
            )
            params = OcclusionParams(hue_ranges=VARIETY_HUES[var])
            vis = decode_rle(o["visible_mask"])
            res = occlusion_rate(image, o["visible_box"], vis, params=params)
            alone = occlusion_rate(image, o["visible_box"], params=params)  # no mask at all
            out.append(
                {
                    "true": o["occlusion"],
                    "colour": res.colour,
                    "mask": res.mask,
                    "fused": res.fused,
                    "colour_alone": alone.colour,
                    "variety": var,
                    "kind": kind,
                    "circle": res.circle_source,
                }
            )
    return out


def rmse_table(samples: list[dict], weights) -> dict:
    table = {}
    for lo, hi in [(0.0, 1.01)] + BANDS:
        band = [s for s in samples if lo <= s["true"] < hi]
        key = "all" if (lo, hi) == (0.0, 1.01) else f"{int(lo * 100)}-{min(int(hi * 100), 100)}%"
        row = {"n": len(band)}
        for est in ("colour", "mask", "colour_alone"):
            e = [(s[est] - s["true"]) for s in band if s[est] is not None]
            row[est] = float(np.sqrt(np.mean(np.square(e)))) if e else None
        fused = []
        for s in band:
            if s["colour"] is None and s["mask"] is None:
                continue
            f = (
                s["mask"]
                if s["colour"] is None
                else (
                    s["colour"]
                    if s["mask"] is None
                    else weights[0] * s["colour"] + weights[1] * s["mask"]
                )
            )
            fused.append((0.001 if f < 0.06 else f) - s["true"])
        row["fused"] = float(np.sqrt(np.mean(np.square(fused)))) if fused else None
        table[key] = row
    return table


def bench_occlusion(args) -> dict:
    calib, report = [], []
    for kind in ("apple", "tomato"):
        calib += occlusion_samples(kind, args.scenes, args.seed + 10_000, args.imgsz)
        report += occlusion_samples(kind, args.scenes, args.seed + 20_000, args.imgsz)
    cal = calibrate_occlusion([(s["colour"], s["mask"], s["true"]) for s in calib])
    by_variety = {
        v: rmse_table([s for s in report if s["variety"] == v], cal.weights)["all"]
        for v in ("red", "yellow", "green")
    }
    return {
        "calibrated_weights": cal.weights,
        "calibration_rmse": cal.rmse,
        "n_calibration": cal.n_samples,
        "report_split": rmse_table(report, cal.weights),
        "report_split_default_weights": rmse_table(report, (0.6, 0.4))["all"],
        "by_variety": by_variety,
    }


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def grasp_errors(pose, f: dict) -> tuple[float, float]:
    """Grasp-point error / true diameter: (a) vs. our line cut with the true circle,
    (b) vs. the fully true points (true centre, perpendicular to the true pose vector)."""
    ctr, r, d = np.array(f["center_px"]), f["radius_px"], f["diameter_px"]
    g, origin = np.array(pose.grasp_px), np.array(pose.fruit_center_px)
    v = np.array(pose.vector_px) / np.linalg.norm(pose.vector_px)
    n = np.array([-v[1], v[0]])
    o = origin - ctr
    tb = o @ n
    ts = -tb + np.array([1.0, -1.0]) * np.sqrt(max(tb * tb - (o @ o - r * r), 0.0))
    on_line = origin + ts[:, None] * n
    err_line = float(np.linalg.norm(g - on_line, axis=1).max() / d)
    vt = np.array(f["pose_vector_px"]) / np.linalg.norm(f["pose_vector_px"])
    tp = ctr + np.array([[1.0], [-1.0]]) * r * np.array([-vt[1], vt[0]])
    err_true = min(np.linalg.norm(g - tp, axis=1).max(), np.linalg.norm(g - tp[::-1], axis=1).max())
    return err_line, float(err_true / d)


def bench_pose(args) -> dict:
    """GT amodal fruit and calyx boxes; fruit centre from the box or from the fitted circle."""
    res = {k: {"angle": [], "grasp_line": [], "grasp_true": []} for k in ("fitted", "box")}
    vec3, match_ok, match_n, cut = [], 0, 0, 0
    for image, depth, gt, cam in scenes("tomato", args.scenes, args.seed + 30_000, args.imgsz):
        h, w = image.shape[:2]
        objs = {o["id"]: o for o in gt["objects"]}
        fruits = [o for o in gt["objects"] if o["kind"] == "fruit" and o["labeled"]]
        calyces = [o for o in gt["objects"] if o["kind"] == "calyx" and o["labeled"]]
        pairs = match_calyces([f["amodal_box"] for f in fruits], [c["amodal_box"] for c in calyces])
        match_n += len(pairs)
        match_ok += sum(calyces[ci]["id"] == fruits[fi]["id"] + 1 for fi, ci in pairs)
        for f in fruits:
            c = objs.get(f["id"] + 1)
            if c is None or not f["calyx_visible"] or f["pose_angle_deg"] is None:
                continue
            if not in_frame(f, w, h):  # the GT amodal box is clipped to the frame
                cut += 1
                continue
            dia = estimate_diameter(image, f["amodal_box"], depth, cam)
            centre = dia.center_px if dia.valid else None
            for key, fc in (("fitted", centre), ("box", None)):
                pose = calyx_pose(f["amodal_box"], c["amodal_box"], fruit_center=fc)
                r = res[key]
                if not pose.valid:
                    r["angle"].append(np.inf)
                    continue
                r["angle"].append(angle_diff(pose.angle_deg, f["pose_angle_deg"]))
                e_line, e_true = grasp_errors(pose, f) if pose.grasp_px else (np.inf, np.inf)
                r["grasp_line"].append(e_line)
                r["grasp_true"].append(e_true)
            z = dia.depth_mm if dia.valid else None
            p3 = calyx_pose(f["amodal_box"], c["amodal_box"], None, depth, cam, None, centre, z)
            if p3.vector_cam_mm is not None:
                vec3.append(
                    float(np.linalg.norm(np.subtract(p3.vector_cam_mm, f["pose_vector_cam_mm"])))
                )
    out = {
        f"{key}_centre": {
            "angle_error_deg": stats(r["angle"]),
            "grasp_error_vs_true_contour_on_our_line": stats(r["grasp_line"]),
            "grasp_error_vs_true_points": stats(r["grasp_true"]),
        }
        for key, r in res.items()
    }
    out.update(
        {
            "pose_vector_cam_error_mm": stats(vec3),
            "excluded_cut_by_frame": cut,
            "matcher_accuracy": match_ok / max(match_n, 1),
            "matched_pairs": match_n,
        }
    )
    return out


def bench_ripeness(args) -> dict:
    agree, n, hue, ripe = 0, 0, [], []
    for image, _, gt, _ in scenes("tomato", args.scenes, args.seed + 40_000, args.imgsz):
        for o in gt["objects"]:
            if o["kind"] != "fruit" or not o["labeled"] or o["occlusion"] > 0.3:
                continue
            res = colour_ripeness(image, o["amodal_box"], decode_rle(o["visible_mask"]))
            if not res.valid:
                continue
            n += 1
            agree += res.ripe_red_rule == (o["class_name"] == "tomato_ripe")
            if res.hue_score is not None:
                hue.append(res.hue_score)
                ripe.append(o["ripeness"])
    corr = float(np.corrcoef(hue, ripe)[0, 1]) if len(hue) > 2 else None
    return {
        "red_rule_agreement_with_class": agree / max(n, 1),
        "n": n,
        "hue_score_vs_gt_ripeness_pearson": corr,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=40, help="scenes per kind and section")
    ap.add_argument("--imgsz", type=int, default=640)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sections", default="diameter,occlusion,pose,ripeness")
    ap.add_argument("--out", help="write the results as json")
    args = ap.parse_args()
    common.single_core()
    results = {"scenes_per_kind": args.scenes, "imgsz": args.imgsz}
    fns = {
        "diameter": bench_diameter,
        "occlusion": bench_occlusion,
        "pose": bench_pose,
        "ripeness": bench_ripeness,
    }
    for name in args.sections.split(","):
        t0 = time.perf_counter()
        results[name] = fns[name](args)
        results[name]["seconds"] = round(time.perf_counter() - t0, 1)
        print(json.dumps({name: results[name]}, indent=1), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
