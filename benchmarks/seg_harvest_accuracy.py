"""End-to-end harvest accuracy from a model's predictions on a synthetic segmentation dataset.

For every image of a split written by :func:`fruitnet.data.synthetic.generate_dataset`
(``images/<split>``, ``depth/<split>``, ``gt/<split>/*.json``): model →
:class:`~fruitnet.harvest.pipeline.HarvestPipeline` → predicted fruits matched to the labelled
ground-truth fruits (box IoU ≥ 0.5 against the GT visible box, greedily by score, class-agnostic)
→ errors:

* occlusion RMSE of the value the pipeline reports (with an amodal mask the visible mask against
  the disc fitted on the outline the amodal mask confirms, else the visible mask against the disc
  fitted on it and the image, else the colour rule: :mod:`fruitnet.harvest.occlusion`), overall,
  by cultivar and by GT occlusion band, and the fraction of matched fruits that got a value;
* the disc (visible mask) and amodal-ratio estimates side by side on the same predictions;
* diameter median % error (px, and mm with the rendered depth) of fruits at most 30 % occluded
  and not cut by the frame;
* tomato datasets: calyx pose angle error (GT ``pose_angle_deg``) by the same bands.

The colour rule needs the hue of the variety grown, as an operator would set it: each fruit is
scored with the pipeline whose ``OcclusionParams.hue_ranges`` match its GT cultivar (``cultivar``,
else tomato ripeness class, else the hue of ``mean_rgb``).

``--oracle`` adds pseudo-models built from the ground truth (``oracle-box``: visible boxes only;
``oracle-visible``: plus visible masks; ``oracle-amodal``: plus amodal masks;
``oracle-amodal-boxcrop``: amodal masks cropped to the visible box, what cropping them to the
detection box would cost; fruitnet's assembly crops amodal masks to the wider
:func:`~fruitnet.ops.boxes.amodal_region` instead), which checks the benchmark itself (the
amodal oracle's ratio estimate must have a zero error) and bounds what a model can reach.
``--visible-too`` also runs each amodal model with its amodal masks dropped (its visible masks
alone, what a visible-mask model would hand the pipeline), ``--boxes-too`` with all masks
dropped (the colour rule on the same boxes).

Usage::

    python benchmarks/seg_harvest_accuracy.py --data DIR [--weights [NAME=]W.pt ...] [--oracle]
        [--circle median,fit] [--visible-too] [--boxes-too] [--split val] [--n 100]
        [--calibrate CAL_DIR [--save-calibrators OUT]] [--json results.json] [--md results.md]

``--calibrate CAL_DIR`` fits, for every mask model, an
:class:`~fruitnet.harvest.occlusion_calibrator.OcclusionCalibrator` on its predictions on
another generated set (``fruitnet synth --out CAL_DIR --segments --train 0 --val 300 --seed
3``) and scores the model again with it on ``--data``: fitted and scored on different scenes.

``--circle`` runs every mask model once per visible-mask reference disc
(``OcclusionParams.circle``: ``median`` of the contour / guided-edge / image-edge circles, the
default, or ``fit``, the contour's alone); ``post ms/fruit`` is the CPU time of the pipeline's
post-processing per detected fruit (model excluded).
"""

from __future__ import annotations

# ruff: noqa: E402
import common

common.one_core_environment()  # before numpy loads

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import yaml
from harvest_accuracy import VARIETY_HUES, angle_diff, in_frame, variety

from fruitnet.data.synthetic import decode_rle
from fruitnet.harvest.camera import Intrinsics
from fruitnet.harvest.occlusion import OcclusionParams
from fruitnet.harvest.occlusion_calibrator import fit_occlusion_calibrator
from fruitnet.harvest.pipeline import HarvestPipeline
from fruitnet.ops.boxes import box_iou
from fruitnet.structures.detections import Detections

BANDS = ((0.0, 0.1), (0.1, 0.3), (0.3, 0.5), (0.5, 0.7), (0.7, 1.01))
CULTIVARS = ("red", "yellow", "green")
STEPS = ("diameter", "occlusion", "pose")
ESTIMATES = ("occlusion", "mask", "amodal", "colour")  # reported value, then each estimate


def band_name(lo: float, hi: float) -> str:
    return f"{lo:.1f}–{hi:.1f}" if hi <= 1 else f">{lo:.1f}"


def frames(data: Path, split: str, n: int | None):
    """``(stem, rgb, depth | None, camera, gt)`` for the first ``n`` frames of ``split``."""
    files = sorted((data / "gt" / split).glob("*.json"))
    if not files:
        raise SystemExit(f"seg_harvest_accuracy: no ground truth in {data / 'gt' / split}")
    for f in files[:n]:
        gt = json.loads(f.read_text())
        bgr = cv2.imread(str(data / gt["image"]), cv2.IMREAD_COLOR)
        depth = None
        if gt.get("depth") and (data / gt["depth"]).is_file():
            depth = cv2.imread(str(data / gt["depth"]), cv2.IMREAD_UNCHANGED)
        yield f.stem, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, Intrinsics.from_dict(gt), gt


def cultivar(o: dict) -> str:
    if o.get("cultivar") in CULTIVARS:
        return o["cultivar"]
    if o["class_name"].startswith("tomato"):
        return "red" if o["class_name"] == "tomato_ripe" else "green"
    return variety(o["mean_rgb"]) if o.get("mean_rgb") is not None else "red"


def oracle(kind: str, names: dict[int, str]) -> Callable[[np.ndarray, dict], Detections]:
    """GT labelled objects as detections: visible boxes, plus masks for ``visible``/``amodal``."""

    def predict(image: np.ndarray, gt: dict) -> Detections:
        objs = [o for o in gt["objects"] if o["labeled"]]
        masks = amodal = None
        if kind != "box" and objs:
            masks = np.stack([decode_rle(o["visible_mask"]) for o in objs])
        if kind.startswith("amodal") and objs:
            amodal = np.stack([decode_rle(o["amodal_mask"]) for o in objs])
            if kind == "amodal-boxcrop":
                for m, (x1, y1, x2, y2) in zip(amodal, (o["visible_box"] for o in objs)):
                    m[:y1], m[y2:], m[:, :x1], m[:, x2:] = False, False, False, False
        boxes = np.array([o["visible_box"] for o in objs], np.float32).reshape(-1, 4)
        classes = [o["class_id"] for o in objs]
        return Detections(
            boxes, np.ones(len(objs)), classes, names, masks, image.shape[:2], amodal_masks=amodal
        )

    return predict


def model(weights: str, args) -> tuple[str, str, Callable[[np.ndarray, dict], Detections]]:
    """``(name, mask kind, predict)`` of a checkpoint given as ``[NAME=]PATH``."""
    import fruitnet

    name, _, path = weights.rpartition("=")
    path = Path(path)
    if not name:
        name = path.parent.parent.name if path.parent.name == "weights" else path.stem
    pred = fruitnet.load(path, device=args.device, conf=args.conf, imgsz=args.imgsz)
    kind = ("box", "visible", "amodal")[min(int(getattr(pred, "mask_count", 0)), 2)]
    return name, kind, lambda image, gt: pred.predict(image, bgr=False)


def _boxes_only(predict: Callable[[np.ndarray, dict], Detections]):
    """The same detections without masks (what a box-only model would hand the pipeline)."""

    def boxes(image: np.ndarray, gt: dict) -> Detections:
        d = predict(image, gt)
        return Detections(d.boxes, d.scores, d.classes, dict(d.names), image_shape=d.image_shape)

    return boxes


def _visible_only(predict: Callable[[np.ndarray, dict], Detections]):
    """The same detections without their amodal masks (what a visible-mask model would give)."""

    def visible(image: np.ndarray, gt: dict) -> Detections:
        return replace(predict(image, gt), amodal_masks=None)

    return visible


def match(recs: list, fruits: list[dict], thr: float) -> list[tuple[int, int]]:
    """Greedy by score: each record takes the unmatched GT fruit of highest IoU ≥ ``thr``."""
    if not recs or not fruits:
        return []
    import torch

    pb = torch.tensor([r.box for r in recs], dtype=torch.float64)
    gb = torch.tensor([f["visible_box"] for f in fruits], dtype=torch.float64)
    iou = box_iou(pb, gb).numpy()
    taken, pairs = set(), []
    for i in np.argsort([-r.confidence for r in recs], kind="stable"):
        cand = [(iou[i, j], j) for j in range(len(fruits)) if j not in taken and iou[i, j] >= thr]
        if cand:
            j = max(cand)[1]
            taken.add(j)
            pairs.append((int(i), j))
    return pairs


def evaluate(
    predict, kind: str, args, circle: str = "median", calibrator=None, data: Path | None = None
) -> dict:
    """Run one model over the split of ``data`` (default ``args.data``); per matched fruit
    samples and the counts. ``circle`` is the visible-mask reference disc
    (``OcclusionParams.circle``), ``calibrator`` the pipeline's ``occlusion_calibrator``."""
    # one pipeline per variety, the colour rule set for it; process() is given the detections
    occ = {c: OcclusionParams(hue_ranges=hues, circle=circle) for c, hues in VARIETY_HUES.items()}
    pipes = {c: HarvestPipeline(predict, steps=STEPS, occlusion=o, occlusion_calibrator=calibrator)
             for c, o in occ.items()}  # fmt: skip
    samples, n_gt, n_pred, n_img, t0 = [], 0, 0, 0, time.perf_counter()
    post, n_post = 0.0, 0  # CPU seconds of one pipeline's process() and the fruits it saw
    for stem, image, depth, cam, gt in frames(data or args.data, args.split, args.n):
        n_img += 1
        dets = predict(image, gt)
        fruits = [o for o in gt["objects"] if o["kind"] == "fruit" and o["labeled"]]
        n_gt += len(fruits)
        wanted = {cultivar(f) for f in fruits} or {"red"}
        recs = {}
        for c in sorted(wanted):
            pipes[c].camera = cam
            c0 = time.process_time()
            recs[c] = pipes[c].process(image, dets, depth)
            post, n_post = post + time.process_time() - c0, n_post + len(recs[c])
        first = recs[min(wanted)]
        valid = [i for i, r in enumerate(first) if r.valid]
        n_pred += len(valid)
        h, w = image.shape[:2]
        for pi, gj in match([first[i] for i in valid], fruits, args.iou):
            f = fruits[gj]
            c = cultivar(f)
            r = recs[c][valid[pi]]
            samples.append(
                {
                    "image": stem,
                    "gt_id": f["id"],
                    "cultivar": c,
                    "true": float(f["occlusion"]),
                    "occlusion": r.occlusion,
                    "source": r.occlusion_source,
                    "mask": r.occlusion_mask,
                    "amodal": r.occlusion_amodal,
                    "colour": r.occlusion_colour,
                    "features": r.occlusion_features,
                    "d_px": r.diameter_px,
                    "d_mm": r.diameter_mm,
                    "true_d_px": f["diameter_px"],
                    "true_d_mm": f["diameter_mm"],
                    "in_frame": in_frame(f, w, h),
                    "pose": r.pose_angle_deg,
                    "true_pose": f["pose_angle_deg"] if f.get("calyx_visible") else None,
                }
            )
    secs = time.perf_counter() - t0
    return {
        "kind": kind,
        "images": n_img,
        "gt_fruits": n_gt,
        "predicted_fruits": n_pred,
        "seconds": round(secs, 1),
        "post_ms_per_fruit": round(1e3 * post / n_post, 2) if n_post else None,
        "samples": samples,
    }


def rmse(samples: list[dict], est: str) -> dict:
    e = [s[est] - s["true"] for s in samples if s[est] is not None]
    return {"n": len(e), "rmse": float(np.sqrt(np.mean(np.square(e)))) if e else None}


def groups(samples: list[dict]) -> dict[str, list[dict]]:
    out = {"all": samples}
    out.update({c: [s for s in samples if s["cultivar"] == c] for c in CULTIVARS})
    for lo, hi in BANDS:
        out[band_name(lo, hi)] = [s for s in samples if lo <= s["true"] < hi]
    return out


def pct_median(samples, key, truth) -> dict:
    e = [abs(s[key] / s[truth] - 1) * 100 for s in samples if s[key] is not None]
    return {"n": len(e), "median_pct": float(np.median(e)) if e else None}


def summarise(res: dict) -> dict:
    s = res.pop("samples")
    out = dict(res, matched=len(s))
    has = sum(x["occlusion"] is not None for x in s)
    out["with_occlusion"] = has / len(s) if s else None
    out["sources"] = {k: sum(x["source"] == k for x in s) for k in sorted({x["source"] for x in s})}
    out["occlusion"] = {g: {e: rmse(v, e) for e in ESTIMATES} for g, v in groups(s).items()}
    both = [x for x in s if x["mask"] is not None and x["amodal"] is not None]
    out["circle_fit_vs_amodal"] = {
        g: {"circle_fit": rmse(v, "mask"), "amodal": rmse(v, "amodal")}
        for g, v in groups(both).items()
    }
    light = [x for x in s if x["true"] <= 0.3 and x["in_frame"]]
    out["diameter"] = {
        "px": pct_median(light, "d_px", "true_d_px"),
        "mm": pct_median(light, "d_mm", "true_d_mm"),
        "eligible": len(light),
    }
    posed = [x for x in s if x["true_pose"] is not None]
    if posed:
        out["pose"] = {}
        for g, v in groups(posed).items():
            e = [angle_diff(x["pose"], x["true_pose"]) for x in v if x["pose"] is not None]
            out["pose"][g] = {
                "n": len(v),
                "with_pose": len(e),
                "median_deg": float(np.median(e)) if e else None,
            }
    return out


def fmt(v, spec=".3f") -> str:
    return "–" if v is None else format(v, spec)


def markdown(results: dict[str, dict]) -> str:
    names = list(results)
    lines = [
        "## Summary",
        "",
        "| model | masks | images | GT fruits | matched | with occlusion | "
        "occlusion RMSE | diameter px med. % | diameter mm med. % | pose med. ° | post ms/fruit |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, r in results.items():
        pose = r.get("pose", {}).get("all", {}).get("median_deg")
        occ = r["occlusion"]["all"]["occlusion"]["rmse"]
        lines.append(
            f"| {m} | {r['kind']} | {r['images']} | {r['gt_fruits']} | {r['matched']} | "
            f"{fmt(r['with_occlusion'], '.1%')} | {fmt(occ)} | "
            f"{fmt(r['diameter']['px']['median_pct'], '.2f')} | "
            f"{fmt(r['diameter']['mm']['median_pct'], '.2f')} | {fmt(pose, '.1f')} | "
            f"{fmt(r['post_ms_per_fruit'], '.2f')} |"
        )
    lines += ["", "## Occlusion RMSE of the reported value (n)", ""]
    lines += ["| group | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for g in next(iter(results.values()))["occlusion"]:
        cells = [results[m]["occlusion"][g]["occlusion"] for m in names]
        lines.append(f"| {g} | " + " | ".join(f"{fmt(c['rmse'])} ({c['n']})" for c in cells) + " |")
    for m, r in results.items():
        if r["kind"] == "box":
            continue
        lines += [
            "",
            f"## {m}: estimators on the same predictions (RMSE, n)",
            "",
            "| group | disc (visible mask) | amodal ratio | colour | disc where amodal |",
            "|---|---|---|---|---|",
        ]
        for g, row in r["occlusion"].items():
            cf = r["circle_fit_vs_amodal"][g]["circle_fit"]
            cells = [row["mask"], row["amodal"], row["colour"], cf]
            lines.append(
                f"| {g} | " + " | ".join(f"{fmt(c['rmse'])} ({c['n']})" for c in cells) + " |"
            )
    posed = [m for m in names if "pose" in results[m]]
    if posed:
        lines += ["", "## Calyx pose angle error, median ° (with pose / GT posed)", ""]
        lines += ["| group | " + " | ".join(posed) + " |", "|---" * (len(posed) + 1) + "|"]
        for g in results[posed[0]]["pose"]:
            cells = [results[m]["pose"][g] for m in posed]
            lines.append(
                f"| {g} | "
                + " | ".join(
                    f"{fmt(c['median_deg'], '.1f')} ({c['with_pose']}/{c['n']})" for c in cells
                )
                + " |"
            )
    return "\n".join(lines) + "\n"


def calibrate(name: str, kind: str, predict, args):
    """An OcclusionCalibrator fitted on ``predict``'s matched fruits of ``args.calibrate``."""
    print(f"{name}: fitting a calibrator on {args.calibrate} …", file=sys.stderr, flush=True)
    s = evaluate(predict, kind, args, args.circle[0], data=args.calibrate)["samples"]
    pairs = [(x["features"], x["true"]) for x in s if x["features"] is not None]
    meta = {"model": name, "data": str(args.calibrate), "split": args.split}
    cal = fit_occlusion_calibrator(pairs, amodal=kind == "amodal", meta=meta)
    if args.save_calibrators:
        args.save_calibrators.mkdir(parents=True, exist_ok=True)
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
        cal.save(args.save_calibrators / f"{safe}.json")
    return cal


def dataset_names(data: Path) -> dict[int, str]:
    yml = data / "data.yaml"
    names = yaml.safe_load(yml.read_text()).get("names", {}) if yml.is_file() else {}
    return (
        dict(enumerate(names)) if isinstance(names, list) else {int(k): v for k, v in names.items()}
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="synthetic dataset folder")
    ap.add_argument("--weights", nargs="*", default=[], help="[NAME=]checkpoint, several allowed")
    ap.add_argument("--oracle", action="store_true", help="add GT-mask pseudo-models")
    ap.add_argument(
        "--boxes-too", action="store_true",
        help="also run each mask model with its masks dropped: the colour rule on the same boxes",
    )  # fmt: skip
    ap.add_argument(
        "--visible-too", action="store_true",
        help="also run each amodal model with its amodal masks dropped (its visible masks alone)",
    )  # fmt: skip
    ap.add_argument(
        "--circle",
        type=lambda v: v.split(","),
        default=["median"],
        help="visible-mask reference discs to compare, e.g. median,fit (OcclusionParams.circle)",
    )
    ap.add_argument(
        "--calibrate", type=Path, metavar="DIR",
        help="also run each mask model with an OcclusionCalibrator fitted on its predictions on "
        "DIR (another synthetic set, same --split), reported as 'NAME (calibrated)'",
    )  # fmt: skip
    ap.add_argument("--save-calibrators", type=Path, metavar="DIR",
                    help="write each fitted calibrator to DIR/NAME.json")  # fmt: skip
    ap.add_argument("--split", default="val")
    ap.add_argument("--n", type=int, default=None, help="first N images (default: all)")
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--iou", type=float, default=0.5, help="box IoU to match a GT fruit")
    ap.add_argument("--imgsz", type=int, default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--md", type=Path, help="write the Markdown tables here")
    args = ap.parse_args(argv)
    if not args.weights and not args.oracle:
        ap.error("give --weights and/or --oracle")
    common.single_core()
    names = dataset_names(args.data)
    trained = [model(w, args) for w in args.weights]
    models = list(trained)
    if args.visible_too:
        models += [(f"{n} (visible masks)", "visible", _visible_only(fn))
                   for n, k, fn in trained if k == "amodal"]  # fmt: skip
    if args.boxes_too:
        models += [(f"{n} (boxes only)", "box", _boxes_only(fn))
                   for n, k, fn in trained if k != "box"]  # fmt: skip
    if args.oracle:
        kinds = ("box", "visible", "amodal", "amodal-boxcrop")
        models += [(f"oracle-{k}", k.split("-")[0], oracle(k, names)) for k in kinds]
    results = {}
    for name, kind, predict in models:
        for circle in args.circle if kind != "box" else args.circle[:1]:
            label = name if circle == args.circle[0] else f"{name} (circle={circle})"
            print(f"{label}: {kind} …", file=sys.stderr, flush=True)
            results[label] = summarise(evaluate(predict, kind, args, circle))
        if args.calibrate and kind != "box" and not name.startswith("oracle"):
            cal = calibrate(name, kind, predict, args)
            print(f"{name} (calibrated): {kind} …", file=sys.stderr, flush=True)
            results[f"{name} (calibrated)"] = summarise(
                evaluate(predict, kind, args, args.circle[0], cal)
            )
    if args.json:
        meta = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
        args.json.write_text(json.dumps({"args": meta, "models": results}, indent=1))
    return common.publish(markdown(results), args.md)


if __name__ == "__main__":
    raise SystemExit(main())
