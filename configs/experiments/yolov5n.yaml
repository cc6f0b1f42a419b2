# YOLOv5n with the original anchor-based head and YOLOv5 loss, on the default experiment's schedule.
base: default.yaml
model: yolov5n.yaml
