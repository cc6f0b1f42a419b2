# The default experiment: YOLOv8n at 320² on the embedded synthetic orchard dataset (CPU).
#   python tools/train.py configs/experiments/default.yaml
# Keys not given here take fruitnet's defaults (fruitnet/engine/experiment.py, DEFAULT_TRAIN and
# fruitnet/data/augment.py, DEFAULT_AUGMENT); every run saves the fully resolved config.
model:
  cfg: yolov8.yaml
  scale: n
data: null            # null = the embedded synthetic dataset (400 train / 100 val at 320²)
train:
  epochs: 20
  batch: 16
  imgsz: 320
  device: cpu
  workers: auto
  optimizer: SGD
  lr0: 0.01
  lrf: 0.01
  momentum: 0.937
  weight_decay: 0.0005
  warmup_epochs: 3.0
  schedule: linear
  patience: 50
  seed: 0
augment:
  mosaic: 1.0
  close_mosaic: 5
  hsv_h: 0.015
  hsv_s: 0.7
  hsv_v: 0.4
  translate: 0.1
  scale: 0.5
  fliplr: 0.5
