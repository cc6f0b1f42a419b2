# Direction (next-best-view) model on the backbone of a trained fruitnet detector: features that
# already know fruit, frozen; the P3, P4 and P5 maps pooled and concatenated, then three fully
# connected layers. The detector checkpoint is an argument:
#   train_direction(data, "direction-detector.yaml", pretrained="runs/train/exp/weights/best.pt")
#   python tools/active.py train --data DIR --model direction-detector.yaml --pretrained best.pt
task: direction
imgsz: 224           # a multiple of 32 (P5 is stride 32)
crop_scale: 3.0
label_scale_mm: 30.0
steps: 3

backbone:
  - [-1, 1, DetectorBackbone, {pretrained: null, features: p345, frozen: true}]  # 0 [P3, P4, P5]
head:
  - [-1, 1, GlobalAvgPool, []]                                  # 1 [B, C3 + C4 + C5]
  - [-1, 1, DirectionHead, {hidden: [256, 128], out_features: 9}]  # 2 [B, 9]
