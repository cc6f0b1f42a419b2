# Zhuang et al., Horticulturae 2026, Table 1 (YOLOv8s-ECC, tomato fruit + calyx): the ECA / CA /
# CBAM ablation on YOLOv8s, the paper's 8 groups, with per-class P, R, mAP50 on the synthetic
# tomato data (classes tomato_ripe, tomato_unripe, calyx).
#   python tools/ablate.py configs/ablations/ecc.yaml              # train + measure
#   python tools/ablate.py configs/ablations/ecc.yaml --no-train   # complexity columns only
# Group 8 (all three) equals configs/models/yolov8-ecc.yaml (tests check it).
name: ecc
model: {cfg: yolov8.yaml, scale: s}
data:
  synthetic: {kind: tomato, train: 400, val: 100, imgsz: 320, seed: 0}
# 10 epochs: at 5 no group detects the ~10 px calyx yet (calyx mAP50 <= 0.006 in all 7 groups run).
train: {epochs: 10, imgsz: 320, batch: 16, warmup_epochs: 1.0, workers: 1, plots: false}
augment: {mosaic: 1.0, close_mosaic: 2}
seeds: [0]
benchmark: {imgsz: 640, runtime: "torch,onnx", runs: 20, warmup: 3}
per_class: true
patches:
  ECA:  # after every down-sampling Conv of the backbone ("after each scale-changing layer")
    - insert: {after: {module: Conv, section: backbone}, row: [-1, 1, ECA, []]}
  CA:  # CoordAtt at the end of the backbone, before SPPF
    - insert: {after: 8, row: [-1, 1, CoordAtt, [32]]}
  CBAM:  # right after each up-sample + Concat of the neck
    - insert: {after: [11, 14], row: [-1, 1, CBAM, [16, 7]]}
# The paper's eight groups in this order (its text implies its own numbering differs: "Groups 5
# and 8" differ by ECA, so its Group 5 is CA+CBAM).
groups:
  - {name: "baseline", patches: []}
  - {name: "+ECA", patches: [ECA]}
  - {name: "+CA", patches: [CA]}
  - {name: "+CBAM", patches: [CBAM]}
  - {name: "+ECA+CA", patches: [ECA, CA]}
  - {name: "+ECA+CBAM", patches: [ECA, CBAM]}
  - {name: "+CA+CBAM", patches: [CA, CBAM]}
  - {name: "+ECA+CA+CBAM", patches: [ECA, CA, CBAM]}
reference:  # variants that must equal a shipped model config (tests check it)
  baseline: yolov8.yaml
  +ECA+CA+CBAM: yolov8-ecc.yaml
