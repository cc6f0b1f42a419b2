# Mei et al., Agriculture 2025 (seed 001), Table 7 layout: its "YOLO VX" (YOLOX's decoupled head
# on a C3k2 body) against YOLOv8n, YOLOv10n and YOLOv12n, plus plain YOLOX and YOLO11n (the two
# models YOLO VX is built from), same schedule, on the synthetic apple data.
#   python tools/ablate.py configs/ablations/seed001.yaml              # train + measure
#   python tools/ablate.py configs/ablations/seed001.yaml --no-train   # complexity columns only
#   python tools/ablate.py configs/ablations/seed001.yaml --seeds 0,1,2  # mean ± std, paired t
# YOLOX's smallest scale is "nano" (depthwise head), the analogue of the others' "n".
name: seed001
model: {cfg: yolov8.yaml, scale: n}
data:
  synthetic: {kind: apple, train: 400, val: 100, imgsz: 320, seed: 0}
train: {epochs: 20, imgsz: 320, batch: 16, warmup_epochs: 1.0, workers: 1, plots: false}
augment: {mosaic: 1.0, close_mosaic: 2}
seeds: [0]
benchmark: {imgsz: 640, runtime: "torch,onnx", runs: 30, warmup: 5}
groups:
  - {name: yolov8n}
  - {name: yolov10n, model: {cfg: yolov10.yaml, scale: n}}
  - {name: yolo11n, model: {cfg: yolo11.yaml, scale: n}}
  - {name: yolo12n, model: {cfg: yolo12.yaml, scale: n}}
  - {name: yolox-nano, model: {cfg: yolox.yaml, scale: nano}}
  - {name: yolox-c3k2-nano, model: {cfg: yolox-c3k2.yaml, scale: nano}}
