# Zhang et al., Sensors 2026, Table 2: the C2f-FasterBlock x SE-attention ablation of the
# lightweight YOLOv8n apple detector, as a 2x2 grid on the synthetic apple data.
#   python tools/ablate.py configs/ablations/faster_se.yaml              # train + measure
#   python tools/ablate.py configs/ablations/faster_se.yaml --no-train   # complexity columns only
# The full variant (both "on") equals configs/models/yolov8-faster-se.yaml (tests check it).
name: faster_se
model: {cfg: yolov8.yaml, scale: n}
data:
  synthetic: {kind: apple, train: 400, val: 100, imgsz: 320, seed: 0}
train: {epochs: 5, imgsz: 320, batch: 16, warmup_epochs: 1.0, workers: 1, plots: false}
augment: {mosaic: 1.0, close_mosaic: 2}
seeds: [0]
benchmark: {imgsz: 640, runtime: "torch,onnx", runs: 30, warmup: 5}
patches:
  faster:  # every C2f (backbone and neck) -> C2f-Faster (FasterNet PConv blocks)
    - replace: {layers: every C2f, module: C2fFaster}
  se:  # one SE block (reduction 16) on the SPPF output, feeding all three scales
    - insert: {after: 9, row: [-1, 1, SE, [16]]}
factors:
  C2f-FasterBlock: {"off": [], "on": [faster]}
  SE: {"off": [], "on": [se]}
reference:  # variants that must equal a shipped model config (tests check it)
  baseline: yolov8.yaml
  +SE: yolov8-se.yaml
  +C2f-FasterBlock: yolov8-faster.yaml
  +C2f-FasterBlock+SE: yolov8-faster-se.yaml
