# YOLOv8n with C2f-Faster blocks and SE attention (configs/models/yolov8-faster-se.yaml).
base: default.yaml
model:
  cfg: yolov8-faster-se.yaml
  scale: n
