# YOLOv5n with the original anchor-based head and YOLOv5 loss, on the default data and schedule.
base: default.yaml
model:
  cfg: yolov5.yaml
  scale: n
